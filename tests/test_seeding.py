"""``seed`` shifts every seed of a run; seed=0 changes nothing; the targets stay put."""

from omegaconf import OmegaConf

from rodexp.seeding import apply_run_seed


def _cfg(seed):
    return OmegaConf.create({
        "seed": seed,
        "task": {"name": "deform", "target_seed": 2021, "fit": {"seed": 12345},
                 "servo": {"jacobian_init": {"seed": 0}}},
        "features": {"name": "dae", "seed": 0},
        "backend": {"name": "sim", "camera": {"seed": 0}},
    })


def test_seed_zero_changes_nothing():
    cfg = _cfg(0)
    assert apply_run_seed(cfg) == {}
    assert cfg == _cfg(0)


def test_seed_shifts_every_random_part_but_not_the_targets():
    cfg = _cfg(3)
    shifted = apply_run_seed(cfg)
    assert shifted == {"task.fit.seed": 12348, "task.servo.jacobian_init.seed": 3,
                       "features.seed": 3, "backend.camera.seed": 3}
    assert cfg.task.target_seed == 2021
    assert cfg.task.fit.seed == 12348 and cfg.backend.camera.seed == 3


def test_a_bad_seed_is_named():
    import pytest

    with pytest.raises(ValueError, match="seed must be an integer"):
        apply_run_seed(OmegaConf.create({"seed": "abc"}))
