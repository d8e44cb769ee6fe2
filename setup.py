"""ament_python build script for rail_localization."""

from glob import glob

from setuptools import find_packages, setup

package_name = "rail_localization"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (
            "share/" + package_name + "/config",
            glob("config/*.yaml") + glob("config/*.json") + glob("config/*.xml"),
        ),
    ],
    python_requires=">=3.10",
    install_requires=[
        "setuptools",
        "numpy>=1.24",
        "scipy>=1.10",
        "PyYAML>=6",
        "pyproj>=3.5",
        "matplotlib>=3.6",
        "tqdm>=4.60",
        "rosbags>=0.10",
        "zstandard>=0.22",
    ],
    extras_require={
        "test": [
            "pytest>=7",
            "pytest-timeout>=2",
            "pytest-xdist>=3.5",
            "hypothesis>=6",
            "ruff>=0.5",
            "mypy>=1.8",
            "types-PyYAML",
            "psutil>=5",
            "colcon-common-extensions>=0.3",
            "mcap>=1.2",
            "mcap-ros2-support>=0.5",
        ],
        "ifc": ["ifcopenshell>=0.8"],
    },
    zip_safe=True,
    maintainer="rail_localization developers",
    maintainer_email="dev@rail-localization.invalid",
    description="Rail trolley localization from a railroad model, wheel encoders and landmarks.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "localizer = rail_localization.nodes.localizer:main",
            "postprocess = rail_localization.nodes.postprocess:cli",
            "simulate = rail_localization.nodes.simulate:main",
            "track-info = rail_localization.nodes.track_info:main",
            "gnss-import = rail_localization.nodes.gnss_import:main",
            "compare-survey = rail_localization.nodes.compare_survey:main",
        ],
    },
)
