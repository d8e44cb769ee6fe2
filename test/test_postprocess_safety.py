"""Issue 18 items 1 and 2: postprocess never removes anything but DIR/<bag name>, and leaves
no process or temporary output behind after SIGTERM or kill -9."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from rail_localization import offline, outputs, params
from rail_localization.bag_reader import ReplayError, bag_name
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulationConfig, simulate

EXE = Path(sys.executable).parent / "postprocess"
SHORT = SimulationConfig(
    seed=3, line_length=80.0, forward_distance=20.0, survey_spacing=10.0, stop_duration=1.0
)
LONG = SimulationConfig(
    seed=5, line_length=700.0, forward_distance=620.0, survey_spacing=10.0, speed=2.0
)


def _make(d: Path, config: SimulationConfig, name: str) -> tuple[Path, Path]:
    run = simulate(config)
    track = sim_cli.write_track_file(run, d / f"{name}_track.yaml")
    s0 = sim_cli.initial_track_distance(run, track)
    sim_cli.write_params_file(
        d / f"{name}.yaml", track_file=str(track), initial_track_distance=s0, config=config
    )
    sim_cli.write_bag(run, d / "bags" / name, encoder_input="joint_state")
    return d / "bags" / name, d / f"{name}.yaml"


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("safety")
    bag, yaml_file = _make(d, SHORT, "run")
    mcap = next(bag.glob("*.mcap"))
    shutil.copy(mcap, d / "bags" / "..mcap")
    return {"dir": d, "bag": bag, "params": yaml_file}


def _settings(data: dict[str, Path]) -> params.NodeSettings:
    import yaml

    values = yaml.safe_load(data["params"].read_text())["/**"]["ros__parameters"]
    return params.settings_from_values(values)


def _results(d: Path) -> Path:
    res = d / "results"
    shutil.rmtree(res, ignore_errors=True)
    (res / "sibling").mkdir(parents=True)
    (res / "sibling" / "keep.txt").write_text("mine\n")
    (res / "notes.txt").write_text("mine too\n")
    return res


def _survived(res: Path) -> bool:
    return (res / "sibling" / "keep.txt").read_text() == "mine\n" and (
        res / "notes.txt"
    ).read_text() == "mine too\n"


@pytest.mark.parametrize("name", ["", ".", "..", "a/b"])
def test_bag_names_that_cannot_name_a_directory_are_refused(tmp_path, name):
    if name in ("", ".", ".."):
        p = tmp_path / f"{name}.mcap" if name else Path("/")
        if name:
            p.write_bytes(b"")
        with pytest.raises(ReplayError, match="cannot name an output directory"):
            bag_name(p)
    assert bag_name(tmp_path / "run") == "run"
    assert bag_name(str(tmp_path / "run") + "/") == "run"


@pytest.mark.slow
@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("bag_form", ["dot", "relative", "absolute", "slash", "dotdot_file"])
@pytest.mark.parametrize("output_form", ["up", "absolute"])
def test_a_sibling_output_survives_every_combination(
    short, monkeypatch, overwrite, bag_form, output_form
):
    d = short["dir"]
    res = _results(d)
    (res / "run").mkdir()
    (res / "run" / "old.txt").write_text("old output\n")
    cwd = {"dot": short["bag"], "dotdot_file": d / "bags"}.get(bag_form, d)
    monkeypatch.chdir(cwd)
    bag = {
        "dot": ".",
        "relative": "bags/run",
        "absolute": str(short["bag"]),
        "slash": "bags/run/",
        "dotdot_file": "..mcap",
    }[bag_form]
    output = str(res) if output_form == "absolute" else os.path.relpath(res, cwd)
    settings = _settings(short)
    try:
        offline.process_bag(bag, output, settings, overwrite=overwrite)
        done = True
    except ReplayError as exc:
        assert "\n" not in str(exc)
        done = False
    assert _survived(res)
    if bag_form == "dotdot_file":
        assert not done
    elif overwrite:
        assert done and (res / "run" / "run.mcap").is_file()
        assert not (res / "run" / "old.txt").exists()
    else:
        assert not done and (res / "run" / "old.txt").is_file()
    assert sorted(p.name for p in res.iterdir()) == ["notes.txt", "run", "sibling"]


@pytest.mark.slow
def test_dot_from_inside_a_bag_directory_with_the_executable(short):
    d = short["dir"]
    res = _results(d)
    proc = subprocess.run(
        [
            str(EXE),
            ".",
            "--output",
            "../../results",
            "--overwrite",
            "--ros-args",
            "--params-file",
            str(short["params"]),
        ],
        cwd=short["bag"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert _survived(res) and (res / "run" / "metadata.yaml").is_file()
    proc = subprocess.run(
        [
            str(EXE),
            "..mcap",
            "--output",
            "../results",
            "--overwrite",
            "--ros-args",
            "--params-file",
            str(short["params"]),
        ],
        cwd=d / "bags",
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1 and _survived(res)
    assert proc.stderr.count("\n") == 1 and "cannot name an output directory" in proc.stderr


def test_stale_temporaries_of_the_own_bag_are_removed(tmp_path):
    out = tmp_path / "run"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / ".run.abc123.tmp"
    stale.mkdir()
    (stale / outputs.PID_FILE).write_text(f"{dead.pid}\n")
    unmarked = tmp_path / ".run.old.xyz.tmp"  # from a kill -9 before the pid was written
    unmarked.mkdir()
    live = tmp_path / ".run.live.tmp"
    live.mkdir()
    (live / outputs.PID_FILE).write_text(f"{os.getppid()}\n")  # a running process
    other = tmp_path / ".other.abc.tmp"  # another bag's
    other.mkdir()
    removed = outputs.remove_stale_temporaries(out)
    assert sorted(removed) == sorted([stale, unmarked])
    assert live.is_dir() and other.is_dir() and not stale.exists()


# ---------------------------------------------------------------- signals


@pytest.fixture(scope="module")
def long(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("signals")
    bag, yaml_file = _make(d, LONG, "long")
    return {"dir": d, "bag": bag, "params": yaml_file}


def _start(data: dict[str, Path], out: Path, *, pipe: bool = False) -> subprocess.Popen[bytes]:
    cmd = [
        str(EXE),
        str(data["bag"]),
        "--output",
        str(out),
        "--overwrite",
        "--no-progress",
        "--ros-args",
        "--params-file",
        str(data["params"]),
    ]
    if pipe:
        return subprocess.Popen(
            " ".join(f"'{c}'" for c in cmd) + " | cat",
            shell=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_child(pid: int, timeout: float = 120.0) -> list[psutil.Process]:
    """The postprocess process's children once the background worker exists."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = [k for k in psutil.Process(pid).children(recursive=True) if k.is_running()]
        if kids:
            return kids
        time.sleep(0.05)
    raise AssertionError("postprocess started no background worker")


def _all_gone(procs: list[psutil.Process], timeout: float = 10.0) -> bool:
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    return not alive


def _postprocess_pid(shell: subprocess.Popen[bytes]) -> int:
    end = time.monotonic() + 60
    while time.monotonic() < end:
        for k in psutil.Process(shell.pid).children(recursive=True):
            if "postprocess" in " ".join(k.cmdline()):
                return k.pid
        time.sleep(0.05)
    raise AssertionError("no postprocess process")


@pytest.mark.slow
def test_sigterm_cleans_up_like_sigint(long):
    out = long["dir"] / "out_term"
    proc = _start(long, out)
    kids = _wait_for_child(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.decode().strip().endswith("terminated")
    assert _all_gone(kids)
    assert not any(out.glob(".long.*")) if out.exists() else True


@pytest.mark.slow
def test_kill_9_leaves_no_child_and_the_rerun_removes_its_temporary(long):
    out = long["dir"] / "out_kill"
    shell = _start(long, out, pipe=True)
    pid = _postprocess_pid(shell)
    kids = _wait_for_child(pid)
    end = time.monotonic() + 120  # kill while the output is being written, if we can
    while time.monotonic() < end and not any(out.glob(".long.*.tmp")):
        time.sleep(0.02)
    os.kill(pid, signal.SIGKILL)
    assert _all_gone(kids)
    shell.communicate(timeout=30)  # `postprocess … | cat` ends: nobody holds the pipe
    leftovers = list(out.glob(".long.*.tmp")) if out.exists() else []
    proc = _start(long, out)
    proc.communicate(timeout=300)
    assert proc.returncode == 0
    assert not any(p.exists() for p in leftovers)
    assert not list(out.glob(".long.*"))
    assert (out / "long" / "long.mcap").is_file()


@pytest.mark.slow
def test_sigterm_with_parallel_workers_cleans_up(long):
    out = long["dir"] / "out_jobs"
    second = long["dir"] / "bags" / "long2"
    if not second.exists():
        shutil.copytree(long["bag"], second)
        for f in second.glob("long.*"):
            f.rename(second / f"long2{f.suffix}")
        meta = second / "metadata.yaml"
        meta.write_text(meta.read_text().replace("long.mcap", "long2.mcap"))
    cmd = [
        str(EXE),
        str(long["bag"]),
        str(second),
        "--output",
        str(out),
        "--jobs",
        "2",
        "--overwrite",
        "--no-progress",
        "--ros-args",
        "--params-file",
        str(long["params"]),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # both bag workers inside their bags: each has forked its first background job, which
    # `offline.process_bag` does as it starts on a bag (a bounded wait, not a fixed sleep)
    end = time.monotonic() + 120
    while time.monotonic() < end:
        workers = [
            k for k in psutil.Process(proc.pid).children() if "spawn_main" in " ".join(k.cmdline())
        ]
        with contextlib.suppress(psutil.NoSuchProcess):
            if len(workers) >= 2 and all(w.children() for w in workers):
                break
        time.sleep(0.05)
    else:
        raise AssertionError("the two bag workers did not start on their bags")
    kids = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err.decode()
    assert _all_gone(kids, timeout=30)
    assert not list(out.glob(".long*")) if out.exists() else True
