"""The paper's comparison and ablation, over several seeds.

    compare:  P-MATD3 (MATD3 + PER)  vs  MATD3  vs  MADDPG          (all with the guidance reward)
    ablation: P-L-MATD3 (PER + guidance), L-MATD3 (guidance), P-MATD3 (PER), MATD3 (neither)

Each (variant, seed) trains in a run directory of the run pool (``OUT/runs`` unless given),
named by what it trains, ``<algo>[-per][-guidance]-s<seed>-<hash of the whole config>``, and
is then tested on a fixed set of test episodes (50 per mode, action noise 0.01) with its best
policy. The test seed differs from the training-time evaluation seed that picked the best
policy, so the reported numbers are not the ones the selection saw. Every finished run leaves
``result.json``; a suite that is started again skips finished runs and resumes an interrupted
one from its checkpoint, so an interrupted suite loses at most one checkpoint interval. Two
suites given the same pool share the runs they have in common: the ablation's P-L-MATD3 and
L-MATD3 are the comparison's P-MATD3 and MATD3.

Besides the test, each run reports how fast it learned: the env steps at which its
training-time evaluation first reached the paper's own success at noise 0.01 in both modes
(``evaluation.SUCCESS_BAR``), the sample-efficiency that PER and the guidance reward are for.

And the measures registered before the suites ran (the README records them), where the
variants can still differ when the test at noise 0.01 saturates: the test under action noise
0.05 (``ROBUST_NOISE``), the training-time evaluation at a quarter of the budget, the area
under the evaluation curve, and env steps to the bar counting a run that never got there at
its budget; each gain with a 95 % bootstrap interval and the verdict registered with them.

Outputs: ``results.csv`` (one row per run), ``results.json`` (runs, per-variant means with 95 %
intervals over seeds, improvements), ``reward_curves.png``, ``success_steps.png`` and
``report.md`` (our table beside the paper's numbers).

The modules, lowest first: ``suites`` (the variants, the test, the paper's numbers, each run's
configuration), ``statistics`` (intervals, gains, verdicts, curve measures), ``report`` (the
suite's files and markdown tables; its plots are in ``mjx_grasp.media``), ``runs`` (running
the runs).
"""

from mjx_grasp.experiments.report import (
    GAIN_COLUMNS,
    MEASURE_COLUMNS,
    MEASURE_GAINS,
    REPORT_COLUMNS,
    RUN_FIELDS,
    SPEED_COLUMNS,
    report_markdown,
    write_json,
    write_results,
)
from mjx_grasp.experiments.runs import run_one, run_suite
from mjx_grasp.experiments.statistics import MEASURES, aggregate, curve_measures, env_steps_to_bar, mean_ci, verdict
from mjx_grasp.experiments.suites import (
    EARLY_FRACTION,
    PAPER_GAIN,
    PAPER_SUCCESS,
    ROBUST_NOISE,
    SUITES,
    TEST_EPISODES,
    TEST_NOISE,
    TEST_SEED,
    Variant,
    quick_config,
    run_name,
    variant_config,
)
from mjx_grasp.media import plot_reward_curves, plot_success_steps

__all__ = [
    "EARLY_FRACTION", "GAIN_COLUMNS", "MEASURES", "MEASURE_COLUMNS", "MEASURE_GAINS", "PAPER_GAIN", "PAPER_SUCCESS",
    "REPORT_COLUMNS", "ROBUST_NOISE", "RUN_FIELDS", "SPEED_COLUMNS", "SUITES", "TEST_EPISODES", "TEST_NOISE", "TEST_SEED",
    "Variant",
    "aggregate", "curve_measures", "env_steps_to_bar", "mean_ci", "plot_reward_curves", "plot_success_steps", "quick_config",
    "report_markdown", "run_name", "run_one", "run_suite", "variant_config", "verdict", "write_json", "write_results",
]
