"""The simulator's air (imavctl/sim/air.py): drafts, gusts, downwash, ground effect, against the
textbook oracle (tests/oracles/air.py), and its effect on the dynamics."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import air as oracle

from imavctl.platform.ardrone import X, Y, Z
from imavctl.sim.air import AirField, air_tick
from imavctl.sim.fleet_kernel import M_FLYING, M_HOVERING, M_LANDED
from imavctl.sim.realism import AirConfig, real_profile


def field(seed: int = 1, **changes) -> AirField:
    config = real_profile().air
    for key, value in changes.items():  # e.g. draft={"speed_std_mps": 0.2}
        part = getattr(config, key)
        config = config.model_copy(update={key: part.model_copy(update=value)})
    return AirField(config, np.random.SeedSequence(seed), drone_radius_m=0.3)


def sample(f: AirField, state, codes, t_s: float) -> np.ndarray:
    """Every drone's [wx, wy, wz, az] at t_s, from a fresh gust cursor."""
    out = np.zeros((state.shape[0], 4))
    air_tick(out, state, codes, t_s, f.arrays._replace(cursor=np.zeros(1, dtype=np.int64)))
    return out


def fleet(positions, codes=None) -> tuple[np.ndarray, np.ndarray]:
    state = np.zeros((len(positions), 12))
    for i, (x, y, z) in enumerate(positions):
        state[i, X], state[i, Y], state[i, Z] = x, y, z
    if codes is None:
        codes = [M_FLYING] * len(positions)
    return state, np.array(codes, dtype=np.int64)


def test_draft_is_deterministic_per_seed_and_bounded():
    a, b, c = field(7), field(7), field(8)
    rng = np.random.default_rng(0)
    state, codes = fleet([(x, y, 1.5) for x, y in rng.uniform(-5, 15, (50, 2))])
    samples = []
    for t in (0.0, 3.3, 100.0, 1234.5):
        wa = sample(a, state, codes, t)
        assert np.array_equal(wa, sample(b, state, codes, t))
        samples.append(wa)
        assert not np.array_equal(wa, sample(c, state, codes, t))
    w = np.concatenate(samples)
    # drafts only (no gust is this early or this long? bound with the gust peak added)
    bound = a.draft_bound_mps + np.array([1, 1, 0]) * a.config.gusts.peak_speed_mps
    assert np.all(np.abs(w[:, :3]) <= bound + 1e-12)


def test_draft_has_its_configured_spread():
    f = field(3, gusts={"enabled": False}, downwash={"enabled": False})
    rng = np.random.default_rng(1)
    state, codes = fleet([(x, y, 1.5) for x, y in rng.uniform(-20, 20, (400, 2))])
    w = np.concatenate([sample(f, state, codes, t) for t in np.linspace(0, 2000, 25)])
    std = f.config.draft.speed_std_mps
    assert np.std(w[:, 0]) == pytest.approx(std, rel=0.25)
    assert np.std(w[:, 2]) == pytest.approx(std * f.config.draft.vertical_fraction, rel=0.25)


def test_kernel_matches_the_oracle():
    f = field(5)
    rng = np.random.default_rng(2)
    pos = [(x, y, z) for x, y, z in rng.uniform([-2, -2, 0.02], [2, 2, 3], (12, 3))]
    pos += [(0.0, 0.0, 2.0), (0.1, 0.0, 1.0)]  # one under the other
    state, codes = fleet(pos, [M_FLYING] * 13 + [M_HOVERING])
    amp = f.arrays.draft_amp
    dw = f.config.downwash
    for t in [0.0, 17.0] + [float(g[0]) + 1.0 for g in f.arrays.gusts[:3]]:
        w = sample(f, state, codes, t)
        gx, gy = oracle.gust(f.arrays.gusts.tolist(), f.config.gusts.duration_s, t)
        for i, me in enumerate(pos):
            d = oracle.draft(
                f.arrays.draft_k, f.arrays.draft_omega, f.arrays.draft_phase, amp, me[0], me[1], t
            )
            others = [p for j, p in enumerate(pos) if j != i]
            wz = d[2] + oracle.downwash(
                me, others, 0.3, dw.depth_m, dw.induced_speed_mps, dw.decay_length_m
            )
            az = oracle.ground_effect_acc(me[2], f.config.ground_effect.rotor_radius_m)
            assert w[i] == pytest.approx([d[0] + gx, d[1] + gy, wz, az], abs=1e-12)


def test_downwash_only_below_an_airborne_neighbour():
    f = field(1, draft={"enabled": False}, gusts={"enabled": False})
    upper, below, beside, far_below = (0, 0, 4.5), (0.1, 0, 3.7), (0.6, 0, 3.7), (0, 0, 0.5)
    state, codes = fleet([upper, below, beside, far_below])
    w = sample(f, state, codes, 0.0)
    assert w[1, 2] < -0.5  # under the upper drone's rotors
    assert w[0, 2] == 0.0  # nothing above the upper one
    assert w[2, 2] == 0.0  # beside, outside the cylinder's radius
    assert w[3, 2] == 0.0  # below the cylinder's depth
    state, codes = fleet([upper, below], [M_LANDED, M_FLYING])
    assert sample(f, state, codes, 0.0)[1, 2] == 0.0  # a landed drone blows no air


def test_ground_effect_near_the_floor_only():
    f = field(1, draft={"enabled": False}, gusts={"enabled": False})
    state, codes = fleet([(0, 0, 0.05), (5, 0, 0.3), (10, 0, 1.5)])
    az = sample(f, state, codes, 0.0)[:, 3]
    assert az[0] > az[1] > az[2] > 0.0
    assert az[0] == pytest.approx(9.81 * (1 / (1 - (0.1 / 0.2) ** 2) - 1))
    assert az[2] < 0.01


def test_air_off_gives_still_air():
    config = real_profile().air.model_copy(update={"enabled": False})
    f = AirField(config, np.random.SeedSequence(1), 0.3)
    assert not f.enabled and f.drag_rate_per_s == 0.0
    state, codes = fleet([(0, 0, 0.05), (0, 0, 1.0)])
    assert not sample(f, state, codes, 10.0).any()
    assert AirConfig().enabled  # the default config is on (real)
