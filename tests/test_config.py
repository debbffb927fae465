"""Tests of the scenario configuration: paper defaults, the TOML form and its validation.

``Scenario()`` is the paper scenario (section 5.1 as `docs/model.md` reads it). A user's mistake in
a scenario file must surface as one :class:`ConfigError` naming the offending key, never as an
unrelated exception.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from lmswarm.config import ConfigError, Scenario

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_are_the_paper_values():
    s = Scenario()
    assert s.scenario.target == (300.0, 300.0)
    assert s.scenario.alpha == 22.3
    assert s.scenario.agents == 4
    assert s.scenario.starts == (
        (-500.0, -480.0),
        (-600.0, -600.0),
        (-500.0, -720.0),
        (-400.0, -600.0),
    )
    assert s.agent_starts() == list(s.scenario.starts)
    assert s.scenario.yaw0 == ()  # yaw ~ U(0, 2 pi) from the run's seed
    assert s.scenario.n_steps == 100
    d = s.dynamics
    assert (d.v, d.dt, d.omega_deg, d.fuel0, d.area) == (30.0, 1.0, 15.0, 200.0, 1000.0)
    assert (d.c, abs(d.d)) == (1.0, 1.0)
    assert d.omega == pytest.approx(math.radians(15.0))
    k = s.seeker
    assert (k.mu, k.range_max, k.sigma_rss, k.xi, k.t_df, k.t_scale) == (
        66.8,
        600.0,
        3.0,
        0.3,
        5.0,
        1.0,
    )
    assert k.gauss_sd == pytest.approx(math.pi / math.sqrt(12.0), rel=1e-15)
    assert k.fov_deg == 60.0 and k.beyond_range == "silent"
    assert s.quantizer.bits == 4 and s.quantizer.levels == 16
    assert (s.prior.alpha_min, s.prior.alpha_max) == (5.0, 100.0)
    assert s.planner.horizon == 3 and s.planner.method == "proposed"
    assert s.filter.particles >= 200  # the paper's n_p = 200; more is allowed


def test_paper_toml_equals_defaults():
    if not PAPER_TOML.exists():
        pytest.skip(f"{PAPER_TOML} not shipped yet")
    s = Scenario.from_toml(PAPER_TOML)
    assert s == Scenario()
    assert s.digest() == Scenario().digest()


def test_partial_file_overrides_only_its_keys(tmp_path):
    s = Scenario.from_toml(write(tmp_path, "[seeker]\nfov_deg = 90\nmu = 67\n"))
    assert s.seeker.fov_deg == 90.0 and isinstance(s.seeker.fov_deg, float)
    assert s.seeker.mu == 67.0
    assert s.replace(seeker={"fov_deg": 60.0, "mu": 66.8}) == Scenario()
    assert Scenario.from_toml(write(tmp_path, "", "empty.toml")) == Scenario()


def test_dict_round_trip():
    s = Scenario().replace(scenario={"yaw0": [0.1, 0.2, 0.3, 0.4]}, quantizer={"bits": 2})
    assert Scenario.from_dict(s.to_dict()) == s


@pytest.mark.parametrize(
    "text,key",
    [
        ("[seeker]\nfoo = 1\n", "seeker.foo"),
        ("[bogus]\nx = 1\n", "bogus"),
        ("seeker = 3\n", "[seeker]"),
        ("[quantizer]\nbits = 9\n", "quantizer.bits"),
        ("[quantizer]\nbits = 0\n", "quantizer.bits"),
        ("[seeker]\nxi = 2\n", "seeker.xi"),
        ("[seeker]\nfov_deg = 0\n", "seeker.fov_deg"),
        ("[seeker]\nmu = nan\n", "seeker.mu"),
        ('[seeker]\nbeyond_range = "loud"\n', "seeker.beyond_range"),
        ("[filter]\nparticles = 0\n", "filter.particles"),
        ('[filter]\nresampler = "nope"\n', "filter.resampler"),
        ('[planner]\nmethod = "x"\n', "planner.method"),
        ("[planner]\nhorizon = 7\n", "planner.horizon"),
        ("[dynamics]\nomega_deg = 180\n", "dynamics.omega_deg"),
        ("[prior]\nalpha_max = 4\n", "prior.alpha_max"),
        ("[scenario]\ntarget = [5000, 0]\n", "scenario.target"),
        ("[scenario]\nalpha = 200.0\n", "scenario.alpha"),
        # wrong types
        ('[seeker]\nmu = "big"\n', "seeker.mu"),
        ("[filter]\nparticles = 2.5\n", "filter.particles"),
        ('[filter]\nparticles = "many"\n', "filter.particles"),
        ("[filter]\ntempering = 1\n", "filter.tempering"),
        ("[quantizer]\nbits = true\n", "quantizer.bits"),
        ("[planner]\nmethod = 3\n", "planner.method"),
        ("[scenario]\ntarget = 5\n", "scenario.target"),
        ('[scenario]\nstarts = [[1, "a"]]\n', "scenario.starts"),
    ],
)
def test_invalid_values_raise_config_error_naming_key(tmp_path, text, key):
    with pytest.raises(ConfigError) as e:
        Scenario.from_toml(write(tmp_path, text))
    assert key in str(e.value)
    assert "\n" not in str(e.value)  # one line


def test_invalid_toml(tmp_path):
    p = write(tmp_path, "[seeker\nmu = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        Scenario.from_toml(p)


def test_missing_file_and_directory(tmp_path):
    for p in (tmp_path / "absent.toml", tmp_path):
        with pytest.raises(ConfigError) as e:
            Scenario.from_toml(p)
        assert not isinstance(e.value, OSError)
        assert str(p) in str(e.value)


def test_flat_starts_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"scenario\.starts"):
        Scenario.from_toml(write(tmp_path, "[scenario]\nstarts = [1, 2]\n"))


def test_nested_target_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"scenario\.target"):
        Scenario.from_toml(write(tmp_path, "[scenario]\ntarget = [[1, 2], [3, 4]]\n"))


def test_non_utf8_file_raises_config_error(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00a = 1\n")
    with pytest.raises(ConfigError):
        Scenario.from_toml(p)


def test_infinite_dt_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"dynamics\.dt"):
        Scenario.from_toml(write(tmp_path, "[dynamics]\ndt = inf\n"))


def test_replace_and_digest():
    base = Scenario()
    s = base.replace(filter={"particles": 50})
    assert s.filter.particles == 50
    assert s.seeker == base.seeker and s.planner == base.planner
    assert base.filter.particles != 50  # frozen: the original is unchanged
    assert s.digest() != base.digest()
    assert len(s.digest()) == 16
    assert Scenario().digest() == base.digest()  # stable
    assert s.replace(filter={"particles": base.filter.particles}).digest() == base.digest()
    with pytest.raises(ConfigError, match=r"filter\.foo"):
        base.replace(filter={"foo": 1})
    with pytest.raises(ConfigError, match="nosuch"):
        base.replace(nosuch={"x": 1})
    with pytest.raises(ConfigError, match=r"filter\.particles"):
        base.replace(filter={"particles": 0})


def test_digest_covers_the_netem_contents_not_its_name(tmp_path):
    """An edited netem file changes the digest (so no stale run is resumed); the same link model
    under another name or path does not."""
    a = write(tmp_path, "[netem.link]\nloss = 0.0\n", "a.toml")
    b = write(tmp_path, "[netem.link]\nloss = 0.0\n", "b.toml")
    sa = Scenario().replace(comms={"netem": str(a)})
    assert sa.digest() == Scenario().replace(comms={"netem": str(b)}).digest()
    assert sa.digest() == Scenario().digest()  # the file is the "perfect" preset's link model
    before = sa.digest()
    a.write_text("[netem.link]\nloss = 0.9\n")
    assert sa.digest() != before
    assert Scenario().replace(comms={"netem": "lossy-10"}).digest() != before
    assert Scenario().replace(planner={"method": "random"}).digest() != Scenario().digest()


@pytest.mark.parametrize(("agents", "horizon", "ok"), [(4, 3, False), (2, 3, True), (4, 2, True)])
def test_joint_coordination_too_large_is_a_config_error(agents, horizon, ok):
    """Brute force over (3^T)^n joint plans is refused when it may exceed joint_max_candidates
    (20000): 27^4 = 531441 is refused; 27^2 = 729 and 9^4 = 6561 are not."""
    over = {
        "scenario": {"agents": agents},
        "planner": {"coordination": "joint", "horizon": horizon},
    }
    if ok:
        assert Scenario().replace(**over).planner.coordination == "joint"
    else:
        with pytest.raises(ConfigError, match="joint_max_candidates"):
            Scenario().replace(**over)


def test_to_toml_reads_back_equal_with_the_same_digest(tmp_path):
    from lmswarm.config import Scenario

    for sc in (
        Scenario(),
        Scenario().replace(
            scenario={"n_steps": 7, "yaw0": [0.5, 1.0, 2.0, 3.0]},
            comms={"key": 'a "quoted" key', "window": 4},
            filter={"particles": 60, "lik_floor": 1e-300},
            seeker={"fov_deg": 180.0, "beyond_range": "noise"},
        ),
    ):
        p = tmp_path / "s.toml"
        p.write_text(sc.to_toml())
        back = Scenario.from_toml(p)
        assert back == sc and back.digest() == sc.digest()
        p.write_text(sc.to_toml(key=False))
        assert "key" not in p.read_text() and Scenario.from_toml(p).comms.key == ""
