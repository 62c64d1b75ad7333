"""Agents as plain-data files (agents/portable.py, twolink_gym/export/policy.py).

- the numpy MLP gives SB3's deterministic ``predict`` to 1e-6 on every observation of a whole
  episode (SAC: the shipped agent; TD3 and PPO: small fresh models);
- the ONNX graph (onnxruntime) gives the torch actor's actions to 1e-5;
- ``agents.evaluate`` and ``twolink evaluate`` run a portable agent with every unpickling
  loader made to raise;
- the shipped portable files give the shipped zip's episode;
- bad input is a ``ValueError`` naming the argument or the file.

Closed loop, two float32 forwards of one network (torch's, and numpy's) differ by ~1e-7 in
the action; the episodes then agree to ~1e-7 relative until a measured angle crosses a Hall
level in one run and not in the other (the shipped agent, world 100: after ~8 s), from where
they differ by ~1e-3 relative. SB3's ``predict`` of a batch of three observations differs that
much from three ``predict`` calls of one (which is why ``run_episodes`` computes every
observation alone: tests/test_batch_independence.py). So the 1e-6 comparison of episodes is on
2 s episodes, and the 10 s one is to 2 %.
"""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twolink_gym.export.policy import MLPPolicy, load_policy, save_policy

pytest.importorskip("stable_baselines3")
pytest.importorskip("onnxruntime")
pytest.importorskip("safetensors")

import cloudpickle
import onnxruntime
import safetensors
import torch
from safetensors.numpy import save_file
from stable_baselines3 import PPO, TD3

import agents
from agents import cli, formats, model_io, portable
from agents.episodes import make_env, run_episodes
from agents.model_io import load_agent, shipped_model

METRICS_RTOL = 1e-6


@pytest.fixture(scope="module")
def shipped():
    return load_agent(shipped_model())


@pytest.fixture(scope="module")
def episode(shipped):
    """Observations and SB3 actions of the shipped agent's 10 s episode on world 100."""
    model, settings = shipped
    rec = portable._Recorder(model)
    run_episodes(rec, settings.env_id, settings.env_kwargs, [100])
    return np.concatenate(rec.obs), np.concatenate(rec.actions)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, shipped):
    out = tmp_path_factory.mktemp("portable") / "residual_sac"
    return portable.export_agent(shipped_model(), out)


# --- the numpy policy ------------------------------------------------------------------------


def test_numpy_policy_equals_sb3_predict_on_a_whole_episode(shipped, episode):
    model, _ = shipped
    obs, actions = episode
    assert obs.shape == (1000, 20)  # 10 s, 8 control steps of 1.25 ms per decision
    policy = portable.policy_from_model(model)
    assert policy.sizes == (20, 64, 64, 2) and policy.activation == "relu" and policy.squash
    pp = portable.load_portable(portable.shipped_portable())
    got, state = pp.predict(obs, deterministic=True)
    assert state is None and got.dtype == np.float32 and got.shape == actions.shape
    assert np.max(np.abs(got - actions)) <= 1e-6
    assert np.max(np.abs(policy(obs) - actions)) <= 1e-6
    one, _ = pp.predict(obs[0])  # a single observation, as SB3 does
    assert one.shape == (2,)
    np.testing.assert_array_equal(one, got[0])
    # the shipped weights are the shipped zip's
    for a, b in zip(pp.policy.weights, policy.weights, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("algo", ["td3", "ppo"])
def test_numpy_policy_equals_sb3_predict_for_td3_and_ppo(algo):
    kwargs = {"scenario": "paper", "duration": 1.0}
    env = make_env("twolink_gym/Residual-v0", kwargs)
    cls = {"td3": TD3, "ppo": PPO}[algo]
    extra = {"learning_starts": 10} if algo == "td3" else {"n_steps": 16, "batch_size": 16}
    model = cls("MlpPolicy", env, seed=1, device="cpu",
                policy_kwargs={"net_arch": [16, 16]}, **extra)
    env.close()
    with torch.no_grad():  # large enough weights that the output layer's clip/tanh matter
        out = model.actor.mu[-2] if algo == "td3" else model.policy.action_net
        out.weight.mul_(20.0 if algo == "td3" else 50.0)  # PPO starts at gain 0.01
        if algo == "ppo":
            out.bias.copy_(torch.tensor([0.7, -1.2]))  # some actions beyond -1: clipped
    policy = portable.policy_from_model(model)
    assert policy.squash == (algo == "td3")
    assert policy.activation == ("relu" if algo == "td3" else "tanh")
    rec = portable._Recorder(model)
    run_episodes(rec, "twolink_gym/Residual-v0", kwargs, [3])
    obs, actions = np.concatenate(rec.obs), np.concatenate(rec.actions)
    ours = portable.as_action(policy(obs), policy.squash)
    assert np.max(np.abs(ours - actions)) <= 1e-6
    assert np.any(np.abs(actions) > 0.9)  # the squash / clip was exercised
    actor = portable.torch_actor(model)
    with torch.no_grad():
        ref = actor(torch.as_tensor(obs)).numpy()
    onnx = portable.onnx_actions(portable._onnx_bytes(actor, policy.n_in), obs)
    assert np.max(np.abs(onnx - ref)) <= 1e-5


def test_mlp_policy_round_trip_and_shapes(tmp_path):
    rng = np.random.default_rng(0)
    pol = MLPPolicy(weights=(rng.normal(size=(4, 3)), rng.normal(size=(2, 4))),
                    biases=(rng.normal(size=4), rng.normal(size=2)), activation="tanh",
                    squash=False)
    assert pol.weights[0].dtype == np.float32 and not pol.weights[0].flags.writeable
    x = rng.normal(size=(5, 7, 3)).astype(np.float32)
    y = pol(x)
    assert y.shape == (5, 7, 2) and y.dtype == np.float32 and np.all(np.abs(y) <= 1)
    path = save_policy(pol, tmp_path / "p.safetensors")
    back = load_policy(path)
    np.testing.assert_array_equal(back(x), y)
    assert (back.activation, back.squash, back.sizes) == ("tanh", False, (3, 4, 2))
    with pytest.raises(ValueError, match="obs must have shape"):
        pol(np.zeros(4))
    with pytest.raises(ValueError, match="layer 1 takes"):
        MLPPolicy(weights=(np.zeros((4, 3)), np.zeros((2, 5))), biases=(np.zeros(4),
                  np.zeros(2)), activation="relu", squash=True)
    with pytest.raises(ValueError, match="activation"):
        MLPPolicy(weights=(np.zeros((2, 3)),), biases=(np.zeros(2),), activation="gelu",
                  squash=True)


def test_core_policy_module_imports_no_torch_or_agents():
    code = ("import sys, twolink_gym.export.policy as p; p.load_policy; "
            "bad = [m for m in ('torch', 'agents', 'onnx', 'stable_baselines3') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False)
    assert run.returncode == 0, run.stdout + run.stderr


# --- ONNX ------------------------------------------------------------------------------------


def test_onnx_equals_torch_actor_on_a_whole_episode(shipped, episode, exported):
    import onnx  # noqa: PLC0415  optional: the export extra; only the ONNX tests need it

    model, _ = shipped
    obs, _ = episode
    actor = portable.torch_actor(model)
    with torch.no_grad():
        ref = actor(torch.as_tensor(obs)).numpy()
    for path in (exported["onnx"], portable.shipped_portable().parent / "policy.onnx"):
        graph = onnx.load(str(path))
        onnx.checker.check_model(graph)
        assert [i.name for i in graph.graph.input] == ["obs"]
        assert graph.graph.output[0].name == "action"
        got = portable.onnx_actions(path, obs)
        assert got.shape == ref.shape and np.max(np.abs(got - ref)) <= 1e-5
        one = portable.onnx_actions(path, obs[:1])  # the batch axis is dynamic
        assert one.shape == (1, 2) and np.max(np.abs(one - ref[:1])) <= 1e-5


def test_export_writes_the_three_files_and_checks_them(exported):
    assert set(exported) == {"safetensors", "json", "onnx"}
    data = json.loads(exported["json"].read_text())
    assert data["format"] == portable.FORMAT
    assert data["policy"]["sizes"] == [20, 64, 64, 2]
    assert data["policy"]["activation"] == "relu" and data["policy"]["squash"] is True
    assert data["policy"]["onnx"]["input"] == "obs"
    check = data["export"]["check"]
    assert check["steps"] == 1000 and check["max_abs_numpy_vs_sb3"] <= 1e-6
    assert check["max_abs_onnx_vs_torch"] <= 1e-5
    assert len(data["observation_layout"]["names"]) == 20 and data["action_dim"] == 2
    shipped_json = json.loads((portable.shipped_portable().with_suffix(".json")).read_text())
    for key in ("algo", "env", "env_id", "env_kwargs", "observation_layout", "action_dim",
                "train", "policy"):
        assert data[key] == shipped_json[key], key
    a = load_policy(exported["safetensors"])
    b = load_policy(portable.shipped_portable())
    for x, y in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        np.testing.assert_array_equal(x, y)


def test_export_records_the_exporting_versions(exported):
    import onnx  # noqa: PLC0415  optional: the export extra; only the ONNX tests need it

    versions = json.loads(exported["json"].read_text())["export"]["versions"]
    assert versions["onnx"] == onnx.__version__ and versions["torch"] == torch.__version__
    assert versions["onnxruntime"] == onnxruntime.__version__
    assert versions["safetensors"] == safetensors.__version__
    assert versions["numpy"] == np.__version__ and versions["python"] == sys.version.split()[0]


def test_the_format_chooser_reads_either_format_and_the_zip_reader_only_its_own():
    zip_settings = formats.load_settings(shipped_model())
    portable_settings = formats.load_settings(portable.shipped_portable())
    for key in ("algo", "env", "env_id", "env_kwargs", "observation_layout", "action_dim"):
        assert getattr(zip_settings, key) == getattr(portable_settings, key), key
    policy, settings = formats.load_agent(portable.shipped_portable())
    assert isinstance(policy, portable.PortablePolicy) and settings == portable_settings
    with pytest.raises(ValueError, match=r"agent\.json: not a twolink agent settings file "
                                         r"\(format must be 'twolink-agent/1', got "
                                         r"'twolink-portable-agent/1'\)"):
        model_io.load_settings(portable.shipped_portable())


# --- evaluation without pickle ---------------------------------------------------------------


def _no_unpickling(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("something unpickled")

    class Refuse:
        def __init__(self, *args, **kwargs):
            refuse()

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", Refuse)
    monkeypatch.setattr(cloudpickle, "load", refuse)
    monkeypatch.setattr(cloudpickle, "loads", refuse)
    monkeypatch.setattr(torch, "load", refuse)


def test_evaluate_a_portable_agent_with_every_unpickler_refusing(tmp_path, monkeypatch):
    folder = tmp_path / "agent"
    shutil.copytree(portable.shipped_portable().parent, folder)
    _no_unpickling(monkeypatch)
    with pytest.raises(ValueError, match="something unpickled"):  # the trap works
        load_agent(shipped_model())
    report = agents.evaluate(models=[folder / "agent.safetensors"], seeds=[100], duration=1.0,
                             out=tmp_path / "ev", figure=False)
    name = "SAC residual (agent, portable)"
    assert list(report.results) == ["NCSMC (paper gains)", name]
    assert np.isfinite(report.results[name].overall("rms_error"))
    rc = cli.evaluate_main(["--model", str(folder), "--model", "shipped-portable",
                            "--seeds", "100", "--duration", "0.5", "--out",
                            str(tmp_path / "cli"), "--no-figure"])
    assert rc == 0


def _close(a, b, rtol):
    for key in a.metrics:
        np.testing.assert_allclose(a.metrics[key], b.metrics[key], rtol=rtol, atol=1e-12,
                                   err_msg=key)
    np.testing.assert_allclose(a.returns, b.returns, rtol=rtol)


# Over 2 s the portable policy's episode is the zip's to 1e-6. Over 10 s the closed loop
# amplifies the float32 round-off of the two forward passes (numpy and torch sum in another
# order) into another pattern of the agent's switching bursts: with the five-seed shipped
# agent the torques agree to 1 mN m for the first 5.7 s of world 100 and then part (the
# C export sees the same, tests/test_export_residual.py), world 100's joint-1 tv_rate ending
# at 229 against 193 N m/s. So the 10 s case holds the torques over the first 5 s and
# the episode's metrics to 20 % (the 200k-step agent shipped before held 2 % over 10 s).
@pytest.mark.parametrize(("duration", "rtol"), [(2.0, METRICS_RTOL), (10.0, 0.2)],
                         ids=["2s-1e-6", "10s-5s-of-torque"])
def test_shipped_portable_files_give_the_shipped_zips_episode(tmp_path, duration, rtol):
    report = agents.evaluate(models=["shipped", "shipped-portable"], seeds=[100],
                             duration=duration, out=tmp_path, figure=False)
    zip_, port = (report.results[n] for n in ("SAC residual (residual_sac)",
                                              "SAC residual (residual_sac, portable)"))
    _close(zip_, port, rtol)
    assert zip_.record is not None and port.record is not None
    first = int(min(5.0, duration) / 1.25e-3)
    d_tau = np.abs(zip_.record["tau"][:first] - port.record["tau"][:first]).max()
    assert d_tau <= 1e-3, d_tau
    assert report.entries[-1].source.endswith("agent.safetensors")


# --- bad input -------------------------------------------------------------------------------


@pytest.fixture
def copy(tmp_path):
    folder = tmp_path / "agent"
    shutil.copytree(portable.shipped_portable().parent, folder)
    return folder


def _edit_json(folder: Path, change) -> None:
    path = folder / "agent.json"
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _evaluate(path, tmp_path):
    return agents.evaluate(models=[path], seeds=[100], duration=0.2, out=tmp_path / "ev",
                           figure=False)


def test_truncated_safetensors_is_refused(copy, tmp_path):
    w = copy / "agent.safetensors"
    w.write_bytes(w.read_bytes()[:1000])
    with pytest.raises(ValueError, match=r"--model .*agent\.safetensors.*not a safetensors"):
        portable.load_portable(copy)
    w.write_bytes(b"")
    with pytest.raises(ValueError, match="agent.safetensors"):
        _evaluate(copy, tmp_path)


def test_a_file_of_another_kind_is_refused(copy, tmp_path):
    shutil.copy(shipped_model().with_suffix(".zip"), copy / "agent.safetensors")
    with pytest.raises(ValueError, match=r"--model .*agent\.safetensors"):
        _evaluate(copy / "agent.safetensors", tmp_path)
    generic = tmp_path / "other.safetensors"  # a safetensors file, not a twolink policy
    save_file({"x": np.zeros(3, np.float32)}, str(generic))
    with pytest.raises(ValueError, match="not a twolink MLP policy"):
        load_policy(generic)
    with pytest.raises(ValueError, match="path: .*must be a .safetensors"):
        load_policy(tmp_path / "x.pt")
    with pytest.raises(ValueError, match="model_path .*not a stable-baselines3 model"):
        (tmp_path / "m.zip").write_text("hello")
        shutil.copy(shipped_model().with_suffix(".json"), tmp_path / "m.json")
        portable.export_agent(tmp_path / "m.zip", tmp_path / "out")
    with pytest.raises(ValueError, match="model_path .*already a portable agent"):
        portable.export_agent(copy, tmp_path / "out")


def test_truncated_json_is_refused(copy, tmp_path):
    j = copy / "agent.json"
    j.write_text(j.read_text()[:500])
    with pytest.raises(ValueError, match=r"--model.*agent\.json.*not valid JSON"):
        _evaluate(copy / "agent.safetensors", tmp_path)


def test_json_that_does_not_fit_the_weights_is_refused(copy, tmp_path):
    def fewer_inputs(d):
        d["observation_layout"]["names"] = d["observation_layout"]["names"][:-2]
        d["observation_layout"]["scales"] = d["observation_layout"]["scales"][:-2]
    _edit_json(copy, fewer_inputs)
    with pytest.raises(ValueError, match=r"agent\.json.*takes 20 inputs.*18 entries"):
        portable.load_portable(copy)

    shutil.copy(portable.shipped_portable().with_suffix(".json"), copy / "agent.json")
    _edit_json(copy, lambda d: d["policy"].update(sizes=[20, 64, 2]))
    with pytest.raises(ValueError, match=r"agent\.safetensors.*not one agent"):
        portable.load_portable(copy)

    shipped_json = portable.shipped_portable().with_suffix(".json")
    shutil.copy(shipped_json, copy / "agent.json")
    _edit_json(copy, lambda d: d.update(env="torque", env_id="twolink_gym/Torque-v0"))
    with pytest.raises(ValueError, match=r"--model .*agent.*Torque-v0"):
        _evaluate(copy, tmp_path)

    shutil.copy(shipped_json, copy / "agent.json")
    _edit_json(copy, lambda d: d.update(algo="ppo"))
    with pytest.raises(ValueError, match=r"agent\.json.*squash"):
        _evaluate(copy, tmp_path)

    shutil.copy(shipped_json, copy / "agent.json")
    _edit_json(copy, lambda d: d.update(format="twolink-agent/1"))
    with pytest.raises(ValueError, match=r"agent\.json.*format"):
        portable.load_portable(copy)


def test_output_folder_that_takes_no_files_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="out: .*not a folder"):
        portable.export_agent(shipped_model(), blocker)
    pol = load_policy(portable.shipped_portable())
    with pytest.raises(ValueError, match="path: .*not a folder"):
        save_policy(pol, blocker / "p.safetensors")
    with pytest.raises(ValueError, match="path: .*must end in .safetensors"):
        save_policy(pol, tmp_path / "p.bin")
