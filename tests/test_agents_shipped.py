"""The trained residual agent shipped in agents/models/ loads and evaluates (fresh install)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents import cli
from agents.model_io import load_settings, shipped_model


def test_shipped_model_loads_and_evaluates(tmp_path: Path) -> None:
    path = shipped_model()
    assert path.with_suffix(".zip").stat().st_size < 5e6
    settings = load_settings(path)
    assert settings.env == "residual" and settings.env_kwargs["scenario"] == "uncertain"
    assert settings.env_kwargs["action_filter_hz"] == 5.0
    assert not set(settings.train["training_worlds"]) & set(range(100, 110))
    command = settings.train["command"].split()
    assert command[:2] == ["twolink", "train"] and "--seed" in command
    pairs = set(zip(command, command[1:], strict=False))
    assert {("--env", "residual"), ("--algo", "sac")} <= pairs
    rc = cli.evaluate_main(["--model", "shipped", "--seeds", "100", "--duration", "1",
                            "--out", str(tmp_path), "--no-figure", "--json",
                            str(tmp_path / "s.json")])
    assert rc == 0
    pols = json.loads((tmp_path / "s.json").read_text())["policies"]
    assert [p["name"] for p in pols] == ["NCSMC (paper gains)", "SAC residual (residual_sac)"]
    assert all(np.isfinite(p["mean_rms_error"]) for p in pols)
    assert pols[1]["rms_error"] != pols[0]["rms_error"]  # a trained residual, not zero
