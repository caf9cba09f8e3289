"""Every sweep-based figure script runs on a reduced setting and writes its outputs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script, figures, result", [
    ("fig_5_5_and_5_13", ["fig_5_5.png", "fig_5_13.png", "adaptive_vs_pi.png"], "fig_5_5_and_5_13.json"),
    ("latency_study", ["latency_study.png"], "latency_study.json"),
])
def test_figure_script_runs_reduced(tmp_path, script, figures, result):
    code = load(script).main(["--reduced", "--workers", "1", "--sweep-dir", str(tmp_path / "sweep"),
                              "--figures-dir", str(tmp_path / "fig"), "--results-dir", str(tmp_path / "res")])
    assert code == 0
    for name in figures:
        assert (tmp_path / "fig" / name).stat().st_size > 2000
    data = json.loads((tmp_path / "res" / result).read_text())
    if script == "latency_study":
        for law in ("adaptive", "pi"):
            assert data["laws"][law]["latency_s"] == [0.0, 0.1, 0.2]
            assert sum(data["laws"][law]["completed"]) + sum(data["laws"][law]["crashed"]) <= 3
    else:
        assert data["runs"] == 8 and data["points"] == 2
