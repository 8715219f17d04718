"""The shield as a teacher that steps back: how likely it is to intervene, over training.

Behind a shield that always masks and replaces, a policy never meets the consequence of an
unsafe pick, and without the shield it makes them (issue 27). With ``[safety] teacher_fade``
the shield intervenes at each step only with a probability that fades from ``teacher_p0`` to 0
over ``teacher_fade_share`` of the training budget; where it does not intervene it still
judges (``info["unsafe_mask"]``), so a learner that keeps to its judgement (DQN's
``shield_margin``, PPO's ``shield_coef``) is taught on the states its own policy reaches, and
by the end of the fade the policy that trains is the one that drives.

    linear:       p(x) = p0 * (1 - x)
    exponential:  p(x) = p0 * (r^x - r) / (1 - r),  r = 0.01 (a tenth of p0 at x = 0.5)
    x = decisions so far / (teacher_fade_share * budget), from 0 to 1; p = 0 beyond

The training loop knows the run's global decision count; the env learns it through the reset
seed, which is what every path that rebuilds an episode carries and nothing else (the resume
replay, a restarted worker, a Ray actor, a rollout played in a worker): a training seed (below
2^32) plus ``(stage + 1) * 2^32``, with the fade's progress in ``STAGES`` steps. The env strips
the stage again, so the traffic of a seed is the same whatever the stage, and draws each step's
"does the shield intervene" from a generator seeded by the episode, so an episode is the same
for the same seed and actions (resume stays exact).
"""

from __future__ import annotations

from drive_rl.config import SafetyConfig

STAGES = 1000
"""The fade's progress is counted in steps of 1/STAGES of the faded share of the budget."""
_STAGE_UNIT = 2**32  # reset seeds below it carry no stage (training seeds lie in [2^31, 2^32))
_EXPONENTIAL_FLOOR = 0.01


def stage_of(decisions: int, budget: int, config: SafetyConfig) -> int:
    """How far the fade has gone after ``decisions`` of a ``budget``: 0 .. STAGES."""
    faded_over = config.teacher_fade_share * budget
    return min(STAGES, int(decisions * STAGES // max(faded_over, 1.0)))


def staged_seed(seed: int, stage: int) -> int:
    """A reset seed that also carries the fade's stage (see the module docstring)."""
    if not 0 <= seed < _STAGE_UNIT:
        raise ValueError(f"reset seed {seed} outside [0, 2^32): it cannot carry a stage")
    return seed + (stage + 1) * _STAGE_UNIT


def split_seed(seed: int) -> tuple[int, int | None]:
    """The plain reset seed and the stage it carries (None: a seed without one)."""
    stage = seed // _STAGE_UNIT - 1
    return (seed % _STAGE_UNIT, stage) if stage >= 0 else (seed, None)


def intervene_probability(config: SafetyConfig, stage: int | None) -> float:
    """How likely the shield is to intervene at a step of an episode reset at ``stage``
    (None: outside training, or no fade: the shield as configured, always)."""
    if stage is None or not config.fades:
        return 1.0
    x = min(stage, STAGES) / STAGES
    if config.teacher_fade == "linear":
        return config.teacher_p0 * (1.0 - x)
    r = _EXPONENTIAL_FLOOR
    return config.teacher_p0 * max(0.0, (r**x - r) / (1.0 - r))
