"""Without the optional ifcopenshell, an IFC track file gives one line naming the extra.

Runs whether or not ifcopenshell is installed (the import is refused here either way)."""

from __future__ import annotations

import builtins
from pathlib import Path
from typing import Any

import pytest

from rail_localization import TrackFileError, load_track
from rail_localization.design import DesignError, load_design


def _refuse_ifcopenshell(monkeypatch: pytest.MonkeyPatch) -> None:
    real = builtins.__import__

    def fake(name: str, *args: Any, **kw: Any) -> Any:
        if name == "ifcopenshell" or name.startswith("ifcopenshell."):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", fake)


def test_missing_ifcopenshell_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "line.ifc"
    p.write_text("ISO-10303-21;\nEND-ISO-10303-21;\n", encoding="utf-8")
    _refuse_ifcopenshell(monkeypatch)
    for load in (lambda: load_design(p, geoid_undulation=50.0), lambda: load_track(p)):
        with pytest.raises(DesignError) as e:
            load()
        msg = str(e.value)
        assert isinstance(e.value, TrackFileError)
        assert "\n" not in msg and "pip install -e .[ifc]" in msg and str(p) in msg
