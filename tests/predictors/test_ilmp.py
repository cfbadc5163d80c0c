"""ILMP: features, rollout, guard, model files, and torch/numpy agreement."""

from __future__ import annotations

import itertools
import math
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from game.state import TerminalState
from predictors import Channel, MotionPredictor, make_predictor
from predictors.features import box_spec, features_at, trial_samples, user_spec
from predictors.ilmp import GuardParams, ILMPredictor
from predictors.mlp import NumpyMLP
from predictors.model_file import ChannelModel, ModelBundle, ModelFileError, load_model, save_model


def normalised(spec, horizon=None):
    spec = replace(spec, horizon=horizon or spec.horizon)
    return replace(
        spec,
        x_mean=(0.0,) * spec.n_inputs,
        x_std=(1.0,) * spec.n_inputs,
        y_mean=(0.0,) * spec.horizon,
        y_std=(1.0,) * spec.horizon,
    )


def random_model(spec, seed=0, hidden=16) -> ChannelModel:
    rng = np.random.default_rng(seed)
    sizes = [spec.n_inputs, hidden, spec.horizon]
    ws = [rng.normal(0, 0.1, (sizes[i + 1], sizes[i])) for i in range(2)]
    bs = [rng.normal(0, 0.1, sizes[i + 1]) for i in range(2)]
    return ChannelModel(spec, NumpyMLP(ws, bs))


def constant_mlp(spec, v) -> NumpyMLP:
    """A one-layer network that always predicts the velocities ``v`` (to test the rollout)."""
    return NumpyMLP([np.zeros((spec.horizon, spec.n_inputs))], [np.asarray(v, dtype=float)])


class FlatTarget:
    def window(self, t0, spec):
        return np.zeros(spec.n_targets)


def test_features_match_a_hand_built_example():
    spec = replace(user_spec(), history=3, target_from=-1, target_to=2)
    hist = {
        "proxy_x_m": np.array([0.10, 0.11, 0.12]),
        "proxy_v_m_s": np.array([1.0, 1.0, 1.0]),
        "box_x_m": np.array([0.09, 0.10, 0.11]),
        "handle_force_n": np.array([5.0, 6.0, 7.0]),
    }
    targets = np.array([0.11, 0.12, 0.13, 0.14])
    x = features_at(spec, hist, targets)
    # Positions relative to the latest own position (0.12); velocity and force as they are.
    expected = [-0.02, -0.01, 0.0, 1, 1, 1, -0.03, -0.02, -0.01, 5, 6, 7, -0.01, 0.0, 0.01, 0.02]
    assert x == pytest.approx(expected)
    assert len(x) == spec.n_inputs


def test_vectorised_training_samples_agree_with_the_online_features():
    spec = replace(user_spec(), residual=False)
    n = 200
    t = np.arange(n) * 0.01
    series = {
        "proxy_x_m": 0.1 * np.sin(t),
        "proxy_v_m_s": 0.1 * np.cos(t),
        "box_x_m": 0.1 * np.sin(t - 0.05),
        "box_v_m_s": 0.1 * np.cos(t - 0.05),
        "handle_force_n": np.cos(3 * t),
    }
    target = 0.1 * np.sin(np.arange(n + 60) * 0.01 + 0.2)
    x, y = trial_samples(spec, series, target)
    k = 40  # the row of packet k: first usable is max(history - 1, 10) = 10
    row = k - 10
    hist = {name: series[name][k - 9 : k + 1] for name in spec.inputs}
    assert x[row] == pytest.approx(features_at(spec, hist, target[k - 10 : k + 51]))
    # Outputs: the interval-mean velocities of the next 10 intervals.
    expected = (series["proxy_x_m"][k + 1 : k + 11] - series["proxy_x_m"][k : k + 10]) / 0.01
    assert y[row] == pytest.approx(expected)
    residual = trial_samples(replace(spec, residual=True), series, target)[1]
    assert residual[row] == pytest.approx(expected - series["proxy_v_m_s"][k])


def packet(k, x, v, bx=0.0, bv=0.0, f=0.0):
    return TerminalState(1, k, k * 0.01, x, v, bx, bv, f)


def feed(pred, n, x0=0.0, v=0.0):
    for k in range(n):
        pred.observe(packet(k, x0 + v * k * 0.01, v), k * 0.01 + 0.03)


def test_rollout_follows_the_papers_formula_on_a_known_velocity_sequence():
    spec = normalised(user_spec())
    v_seq = np.linspace(0.1, 0.3, 10)  # the "predicted" next 10 velocities
    model = ChannelModel(replace(spec, residual=False), constant_mlp(spec, v_seq))
    loose = GuardParams(radius0_m=1.0, accel_m_s2=1e6, a_max_m_s2=1e6, fallback_radii=1e6)
    pred = ILMPredictor(Channel.PROXY, model, FlatTarget(), loose)
    feed(pred, 10, x0=0.05, v=0.1)
    t0 = 9 * 0.01
    x0 = 0.05 + 0.1 * 9 * 0.01
    # Velocities held over their 10-ms intervals, integrated at T_loc: x̂_j = x0 + Σ v̂_r T_loc.
    v_ms = np.repeat(v_seq, 10)
    for j in (1, 7, 30, 55, 100):
        x, _ = pred.predict(t0 + j * 0.001)  # type: ignore[misc]
        assert x == pytest.approx(x0 + np.sum(v_ms[:j]) * 0.001, abs=1e-12)
    # The velocity it returns is smooth: no 10-ms steps for the damping term.
    vs = [pred.predict(t0 + j * 0.001)[1] for j in range(1, 100)]  # type: ignore[index]
    assert max(abs(b - a) for a, b in itertools.pairwise(vs)) < 0.0025
    # Beyond the horizon it rolls on with the last velocity.
    x_end, _ = pred.predict(t0 + 0.1)  # type: ignore[misc]
    x_more, _ = pred.predict(t0 + 0.12)  # type: ignore[misc]
    assert x_more - x_end == pytest.approx(vs[-1] * 0.02, rel=0.05)


def test_guard_keeps_a_wild_model_near_cvmp_and_falls_back_smoothly():
    spec = normalised(user_spec())
    wild = ChannelModel(replace(spec, residual=False), constant_mlp(spec, np.full(10, 50.0)))
    guard = GuardParams()
    pred = ILMPredictor(Channel.PROXY, wild, FlatTarget(), guard)
    cvmp = make_predictor("cvmp", Channel.PROXY)
    xs = []
    steps = []
    for k in range(60):
        p = packet(k, 0.001 * k, 0.1)
        pred.observe(p, k * 0.01 + 0.05)
        cvmp.observe(p, k * 0.01 + 0.05)
        for ms in range(10):
            t = k * 0.01 + 0.05 + ms * 0.001
            x, v = pred.predict(t)  # type: ignore[misc]
            xc, _ = cvmp.predict(t)  # type: ignore[misc]
            age = t - k * 0.01
            assert abs(x - xc) <= guard.radius0_m + 0.5 * guard.accel_m_s2 * age**2 + 1e-12
            assert abs(v) <= 1.5 + 1.0
            if ms:
                steps.append(abs((x - xc) - xs[-1]))
            xs.append(x - xc)
    assert pred.fallbacks == 1  # it gave up on the model once, and stayed with CVMP
    assert abs(xs[-1]) < 1e-9  # fully back on CVMP
    # Between packets the guarded state glides (the radius grows with age); trust ramps over
    # 10 packets, so no tick moves the copy by more than a tenth of a millimetre.
    assert max(steps) < 1e-4


def test_the_folded_network_in_the_predictor_equals_the_plain_one():
    """Normalisation and the relative-position shift folded into the layers change nothing."""
    rng = np.random.default_rng(5)
    spec = user_spec()
    n = spec.n_inputs
    spec = replace(
        spec,
        x_mean=tuple(rng.normal(0, 0.1, n)),
        x_std=tuple(rng.uniform(0.5, 2.0, n)),
        y_mean=tuple(rng.normal(0, 0.05, 10)),
        y_std=tuple(rng.uniform(0.05, 0.2, 10)),
    )
    model = random_model(spec, seed=4)

    class Window:
        def window(self, t0, spec):
            return 0.05 + 0.01 * np.arange(spec.n_targets) + t0

    loose = GuardParams(radius0_m=1.0, accel_m_s2=1e6, a_max_m_s2=1e6, v_max_m_s=1e6)
    pred = ILMPredictor(Channel.PROXY, model, Window(), loose)
    packets = [
        TerminalState(1, k, k * 0.01, 0.1 + 0.002 * k, 0.2, 0.09 + 0.002 * k, 0.19, 3.0 + k)
        for k in range(12)
    ]
    for p in packets:
        pred.observe(p, p.t_sent_s + 0.03)
    last = packets[-1]
    hist = {name: np.array([getattr(p, name) for p in packets[-10:]]) for name in spec.inputs}
    x = features_at(spec, hist, Window().window(last.t_sent_s, spec))
    z = (x - np.asarray(spec.x_mean)) / np.asarray(spec.x_std)
    v = model.mlp(z) * np.asarray(spec.y_std) + np.asarray(spec.y_mean) + last.proxy_v_m_s
    assert pred._knots_v == pytest.approx(v.tolist(), abs=1e-12)


def test_ilmp_shares_the_interface_and_reads_both_channels(tmp_path):
    bundle = ModelBundle(
        random_model(normalised(user_spec())), random_model(normalised(box_spec()))
    )
    for channel in Channel:
        p = make_predictor("ilmp", channel, target=FlatTarget(), model=bundle)
        assert isinstance(p, MotionPredictor)
        assert p.predict(0.0) is None
        feed(p, 12, x0=0.1, v=0.05)
        assert p.predict(0.15) is not None
    with pytest.raises(ValueError, match="target"):
        make_predictor("ilmp", Channel.PROXY, model=bundle)


def bundle_file(tmp_path: Path) -> tuple[Path, ModelBundle]:
    bundle = ModelBundle(
        random_model(normalised(user_spec()), 1),
        random_model(normalised(box_spec()), 2),
        GuardParams().to_json(),
        {"note": "test"},
    )
    path = tmp_path / "m.npz"
    save_model(path, bundle)
    return path, bundle


def test_model_file_round_trips(tmp_path):
    path, bundle = bundle_file(tmp_path)
    loaded = load_model(path)
    x = np.random.default_rng(3).normal(size=bundle.proxy.features.n_inputs)
    assert loaded.proxy.mlp(x) == pytest.approx(bundle.proxy.mlp(x), abs=0)
    assert loaded.box.features == bundle.box.features
    assert loaded.guard == bundle.guard and loaded.training == {"note": "test"}


def test_corrupted_truncated_and_mismatched_model_files_are_refused(tmp_path):
    path, bundle = bundle_file(tmp_path)
    with np.load(path, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files}
    tampered = dict(arrays)
    tampered["proxy/w0"] = arrays["proxy/w0"] + 1e-3
    np.savez(tmp_path / "tampered.npz", **tampered)
    with pytest.raises(ModelFileError, match="corrupted"):
        load_model(tmp_path / "tampered.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ModelFileError, match="not a readable"):
        load_model(tmp_path / "junk.npz")
    with pytest.raises(ModelFileError, match="no such"):
        load_model(tmp_path / "missing.npz")
    # A model whose layers do not fit its feature layout (say, a longer horizon claimed).
    wrong = ModelBundle(
        random_model(normalised(user_spec()), 1),
        ChannelModel(normalised(box_spec(), horizon=15), bundle.box.mlp),
    )
    save_model(tmp_path / "wrong.npz", wrong)
    with pytest.raises(ModelFileError, match="mismatched"):
        load_model(tmp_path / "wrong.npz")
    assert zipfile.is_zipfile(path)


def test_torch_and_numpy_give_the_same_outputs():
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(101, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
        torch.nn.Linear(64, 10),
    )  # fmt: skip
    params = [p.detach().double().numpy() for p in net.parameters()]
    mlp = NumpyMLP(params[0::2], params[1::2])
    x = np.random.default_rng(0).normal(size=(50, 101))
    with torch.no_grad():
        ref = net(torch.from_numpy(x.astype(np.float32))).double().numpy()
    assert np.max(np.abs(mlp(x) - ref)) <= 1e-5
    assert np.max(np.abs(mlp(x[7]) - ref[7])) <= 1e-5
    assert not math.isclose(float(np.abs(ref).max()), 0.0)
