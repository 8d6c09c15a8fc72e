"""config/variants/robust_ff_pid_dob.yaml: the robust tuner's FF+PID+DOB, layered on
sea.yaml, keeps a stable loop on every plant of the sweep (which the tuner never saw)
with and without the extra sample, and the nominal margins the tuner demands; the
paper's values do not (docs/analysis.md, "Worst-case tuning")."""
import dataclasses

import pytest

from sea_control.params import config_dir, load_layered, load_stack_config
from sea_sim.analysis import sweep, tuning


def robust_cfg():
    return load_layered([config_dir() / "sea.yaml",
                         config_dir() / "variants" / "robust_ff_pid_dob.yaml"])


def unstable_plants(cfg, delay):
    sc = sweep.load_sweep_config()
    scenario = sweep._scenario(sc)
    return sum(not sweep.linear_stable(cfg, "ff_pid_dob",
                                       dataclasses.replace(p, extra_delay_samples=delay),
                                       scenario)
               for p in sweep.draw_samples(sc))


@pytest.mark.parametrize("delay", [0, 1])
def test_the_robust_variant_is_stable_on_every_sweep_plant(delay):
    assert unstable_plants(robust_cfg(), delay) == 0


def test_the_paper_values_are_not():
    assert unstable_plants(load_stack_config(), 1) > 0


def test_the_robust_variant_keeps_the_nominal_margins_of_the_tuner():
    constraints = tuning.load_tuning_config().constraints
    violation, margins = tuning.check_constraints(robust_cfg(), "ff_pid_dob", constraints)
    assert violation == 0.0 and margins["extra_delay_1"]["stable"]


def test_the_robust_variant_sets_only_what_the_tuner_tuned_and_the_warmup():
    base, robust = load_stack_config(), robust_cfg()
    assert robust.mpc == base.mpc and robust.plant == base.plant
    assert robust.safety == dataclasses.replace(base.safety,
                                                dob_warmup_s=robust.safety.dob_warmup_s)
    assert robust.dob.q1_cutoff_hz < base.dob.q1_cutoff_hz
