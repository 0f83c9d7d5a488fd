"""Campaign specs: validation with suggestions, grid × paired Monte Carlo expansion, stable keys."""

from __future__ import annotations

import hashlib
import tomllib
from typing import Any

import numpy as np
import pytest

from darc_cli.campaigns.expand import MAX_RUNS_WITHOUT_YES, check_size, expand, sample_values
from darc_cli.campaigns.spec import load_spec, parse_spec
from darc_cli.config import RunConfig, dump_toml, resolve_config
from darc_cli.errors import DarcError
from tests.campaign_helpers import SMALL


def spec_of(**data: Any) -> Any:
    return parse_spec({"name": "t", "duration": 0.5} | data, "t.toml")


def test_small_spec_expands_grid_times_samples() -> None:
    """2 controllers × 2 payloads × 3 samples: 12 resolved runs, in grid-then-sample order."""
    runs = expand(load_spec(SMALL))
    assert len(runs) == 12
    assert [r.index for r in runs] == list(range(12))
    assert [r.controller for r in runs] == ["pd"] * 6 + ["darc"] * 6
    assert {r.robot for r in runs} == {"ur5"} and {r.duration for r in runs} == {0.5}


def test_samples_are_paired_across_controllers() -> None:
    """Sample i has the same drawn plant and the same run seed under every controller (common random numbers)."""
    runs = expand(load_spec(SMALL))
    by_pair: dict[str, list[Any]] = {}
    for r in runs:
        by_pair.setdefault(r.pair, []).append(r)
    assert len(by_pair) == 6
    for group in by_pair.values():
        assert sorted(r.controller for r in group) == ["darc", "pd"]
        a, b = (tomllib.loads(r.config_toml) for r in group)
        assert a["seed"] == b["seed"]
        assert a["plant"] == b["plant"] and a["disturbance"] == b["disturbance"]
    assert len({r.seed for r in runs}) == 3  # but each sample its own seed


def test_key_is_the_hash_of_the_resolved_config_toml() -> None:
    """A run's key is the hash of its config TOML, which resolves to itself (same key from any expansion)."""
    runs = expand(load_spec(SMALL))
    assert [r.key for r in runs] == [r.key for r in expand(load_spec(SMALL))]
    for run in runs[:3]:
        assert run.key == hashlib.sha256(run.config_toml.encode()).hexdigest()[:16]
        cfg, _ = resolve_config(None, tomllib.loads(run.config_toml))
        assert dump_toml(cfg.model_dump(mode="json", exclude_none=True)) == run.config_toml
        RunConfig.model_validate(tomllib.loads(run.config_toml))


def test_distributions_draw_inside_their_ranges_deterministically() -> None:
    """uniform, truncated normal, loguniform and choice stay in range; the same seed draws the same values."""
    spec = spec_of(monte_carlo={"samples": 50, "seed": 3, "plant.friction_scale": {"normal": [1.0, 0.5], "min": 0.5,
                                                                                    "max": 1.5},
                                "plant.payload.mass_fraction": {"uniform": [0.1, 0.9]},
                                "sensing.velocity_noise": {"loguniform": [1e-4, 1e-2]},
                                "trajectory": {"choice": ["circle", "helix"]}})
    values = sample_values(spec)
    assert values == sample_values(spec)
    fs = np.array([v["plant.friction_scale"] for v in values])
    assert (fs >= 0.5).all() and (fs <= 1.5).all() and fs.std() > 0.1
    mf = np.array([v["plant.payload.mass_fraction"] for v in values])
    assert (mf >= 0.1).all() and (mf <= 0.9).all()
    vn = np.array([v["sensing.velocity_noise"] for v in values])
    assert (vn >= 1e-4).all() and (vn <= 1e-2).all()
    assert {v["trajectory"] for v in values} == {"circle", "helix"}
    other = spec_of(monte_carlo={"samples": 50, "seed": 3, "plant.payload.mass_fraction": {"uniform": [0.1, 0.9]}})
    assert [v["plant.payload.mass_fraction"] for v in sample_values(other)] == mf.tolist()  # own stream per key


def test_vector_uniform_draws_per_component() -> None:
    """A vector key (the payload CoM) draws each component inside its own [a_i, b_i]."""
    spec = spec_of(monte_carlo={"samples": 20, "plant.payload.com": {"uniform": [[-0.05, -0.05, 0.0],
                                                                                 [0.05, 0.05, 0.1]]}})
    com = np.array([v["plant.payload.com"] for v in sample_values(spec)])
    assert com.shape == (20, 3)
    assert (com >= [-0.05, -0.05, 0.0]).all() and (com <= [0.05, 0.05, 0.1]).all()


def test_grid_blocks_and_exclude() -> None:
    """[[grid]] blocks are the union of their products; exclude drops matching points."""
    spec = spec_of(grid=[{"controller.kind": ["pd", "darc"], "seed": [0, 1]}, {"controller.kind": ["nonlinear"]}],
                   exclude=[{"controller.kind": "pd", "seed": 1}])
    runs = expand(spec)
    assert [(r.controller, r.seed) for r in runs] == [("pd", 0), ("darc", 0), ("darc", 1), ("nonlinear", 0)]


@pytest.mark.parametrize(("data", "expected"), [
    ({"duraton": 1.0}, "did you mean 'duration'"),
    ({"grid": {"plant.payload.mas": [1.0]}}, "did you mean 'plant.payload.mass'"),
    ({"grid": {"controler.kind": ["pd"]}}, "did you mean 'controller.kind'"),
    ({"plant": {"frction_scale": 1.0}}, "did you mean 'plant.friction_scale'"),
    ({"monte_carlo": {"sample": 3}}, "did you mean 'samples'"),
    ({"monte_carlo": {"samples": 3, "plant.payload.mas": {"uniform": [0, 1]}}}, "did you mean 'plant.payload.mass'"),
    ({"grid": {"plant.payload": [1.0]}}, "is a table, not a value"),
    ({"grid": {"seed": []}}, "is empty"),
    ({"grid": {"seed": [1, 1]}}, "repeats a value"),
    ({"monte_carlo": {"samples": 2, "plant.friction_scale": {"uniform": [0, 1], "choice": [1]}}}, "exactly one of"),
    ({"monte_carlo": {"samples": 2, "plant.friction_scale": {"uniform": [2.0, 1.0]}}}, "needs a < b"),
    ({"monte_carlo": {"samples": 2, "plant.friction_scale": {"loguniform": [0.0, 1.0]}}}, "0 < a < b"),
    ({"monte_carlo": {"samples": 0}}, "samples"),
    ({"grid": {"seed": [0]}, "exclude": [{"sed": 0}]}, "did you mean 'seed'"),
])
def test_spec_errors_name_the_problem(data: dict[str, Any], expected: str) -> None:
    """Misspelt keys get their probable spelling; empty or repeated axes and malformed distributions are refused."""
    with pytest.raises(DarcError, match=expected) as err:
        spec_of(**data)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("dist", "expected"), [
    ({"plant.payload.mass": {"uniform": [0.0, 10.0]}}, "above ur5's rated payload"),
    ({"plant.friction_scale": {"normal": [1.0, 0.5]}}, "friction_scale"),  # mu − 6σ < 0: negative friction
    ({"plant.viscous": {"choice": [[1.0] * 6, [-1.0] * 6]}}, "negative friction"),
    ({"plant.payload.mass_fraction": {"uniform": [0.5, 1.5]}}, "rated payload"),
])
def test_unphysical_distributions_are_refused_at_load_time(dist: dict[str, Any], expected: str) -> None:
    """A distribution that can draw an unphysical plant is refused while expanding, before any run."""
    spec = spec_of(monte_carlo={"samples": 4} | dist)
    with pytest.raises(DarcError, match=expected):
        expand(spec)


def test_a_million_runs_need_yes() -> None:
    """A grid above the limit is refused (before resolving anything) unless yes=True."""
    spec = spec_of(grid={"seed": list(range(1000)), "plant.friction_scale": [0.5 + i / 1000 for i in range(1000)]})
    assert spec.run_count_bound() == 1_000_000 > MAX_RUNS_WITHOUT_YES
    with pytest.raises(DarcError, match="--yes"):
        check_size(spec, yes=False)
    assert check_size(spec, yes=True) == 1_000_000


def test_same_config_twice_is_refused() -> None:
    """Two grid points that resolve to one config would be one run twice: refused with the fix."""
    spec = spec_of(grid=[{"plant.payload.mass_fraction": [0.0]}, {"plant.payload.mass": [0.0]}])
    with pytest.raises(DarcError, match="same config"):
        expand(spec)


def test_base_file_then_spec_keys_then_axes(tmp_path: Any) -> None:
    """base = "file" is resolved against the spec's folder; the spec's own keys override it; axes override both."""
    (tmp_path / "base.toml").write_text('robot = "ur10"\nduration = 0.4\nscenario = "payload"\n[plant]\nsubsteps = 2\n')
    spec_file = tmp_path / "c.toml"
    spec_file.write_text('name = "b"\nbase = "base.toml"\nduration = 0.3\n[grid]\n"plant.substeps" = [1, 4]\n')
    runs = expand(load_spec(spec_file))
    cfgs = [tomllib.loads(r.config_toml) for r in runs]
    assert [c["robot"] for c in cfgs] == ["ur10", "ur10"] and [c["scenario"] for c in cfgs] == ["payload"] * 2
    assert [c["duration"] for c in cfgs] == [0.3, 0.3] and [c["plant"]["substeps"] for c in cfgs] == [1, 4]
    spec_file.write_text('name = "b"\nbase = "missing.toml"\n')
    with pytest.raises(DarcError, match="does not exist"):
        expand(load_spec(spec_file))
