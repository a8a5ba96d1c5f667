"""The resolved configuration of one run: every knob, validated, one home for each default.

This is the contract between ``experiments.toml`` (loaded and merged by
``torcs_lab.experiments.loader``), the trainer (``torcs_lab.training``), the agent
(``AgentConfig`` is the DDPG agent's own config type) and the database: a run's config is
stored as ``RunConfig.model_dump(mode="json")`` together with ``config_hash()``.

Unknown keys are rejected everywhere (``extra="forbid"``).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from torcs_lab.common.control import Pedals, action_layout, action_repeat
from torcs_lab.common.sensors import (
    DEFAULT_ANGLES,
    MASKS,
    N_RANGE_FINDERS,
    OBSERVATION_FIELDS,
    mirror_map,
    observation_names,
    select_sensors,
)


class _Strict(BaseModel):
    """Frozen, unknown keys rejected.

    ``_added_fields``: knobs added after runs were first recorded. Each defaults to the
    behaviour before it existed, and the config hash leaves it out while it has its
    default, so the runs already in a database keep their identity.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    _added_fields: ClassVar[frozenset[str]] = frozenset()

    def identity(self) -> dict[str, Any]:
        """The JSON form that the config hash is taken of (see ``_added_fields``)."""
        out: dict[str, Any] = {}
        for name, info in type(self).model_fields.items():
            value = getattr(self, name)
            if name in self._added_fields and value == info.get_default(call_default_factory=True):
                continue
            out[name] = value.identity() if isinstance(value, _Strict) else \
                self.model_dump(mode="json", include={name})[name]
        return out


# --------------------------------------------------------------------------- schedules


class LinearSchedule(_Strict):
    """Linear from ``start`` to ``end`` over ``episodes`` episodes, then held at ``end``."""

    kind: Literal["linear"]
    start: float
    end: float
    episodes: Annotated[int, Field(gt=0)]


class StepwiseSchedule(_Strict):
    """Piecewise constant: ``steps = [[at, value], ...]``; the first ``at`` must be 0.

    ``per``: what ``at`` counts, the run's (0-based) episodes (the default) or its
    environment steps, the value of an episode being the one in force at the step where
    the episode starts. A schedule over steps reaches the same point of a run in every
    seed, where one over episodes comes later in a seed whose episodes are longer (the
    seeds that drive: episode 300 came at 171,000-262,000 steps in runs 124-126 of
    results/beyond).
    """

    kind: Literal["stepwise"]
    steps: list[tuple[Annotated[int, Field(ge=0)], float]]
    per: Literal["episode", "step"] = "episode"

    _added_fields = frozenset({"per"})

    @field_validator("steps")
    @classmethod
    def _sorted_from_zero(cls, v: list[tuple[int, float]]) -> list[tuple[int, float]]:
        if not v:
            raise ValueError("stepwise schedule needs at least one [at, value] pair")
        if v[0][0] != 0:
            raise ValueError("stepwise schedule must start at 0 (its first mark: episode or step)")
        eps = [e for e, _ in v]
        if eps != sorted(eps) or len(set(eps)) != len(eps):
            raise ValueError("stepwise schedule points must be strictly increasing")
        return v


def _non_negative(v: list[float]) -> list[float]:
    if any(x < 0 for x in v):
        raise ValueError(f"{v}: every value must be >= 0")
    return v


Scheduled = float | LinearSchedule | StepwiseSchedule
"""A number held constant, or a schedule over episodes (or, stepwise, over steps)."""


def scheduled_value(value: Scheduled, episode: int, step: int = 0) -> float:
    """The value of a scheduled knob at (0-based) ``episode``, which starts at the run's
    environment step ``step`` (read only by a stepwise schedule ``per = "step"``)."""
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, LinearSchedule):
        frac = min(max(episode, 0) / value.episodes, 1.0)
        return value.start + (value.end - value.start) * frac
    clock = step if value.per == "step" else episode
    current = value.steps[0][1]
    for at, v in value.steps:
        if clock >= at:
            current = v
    return current


class EarnedSpeedLimit(_Strict):
    """A speed limit the agent earns (``RunConfig.speed_limit_kmh``), where a schedule
    raises it at fixed steps whatever the agent does.

    The limit starts at ``start``. The trainer judges it over blocks of ``episodes``
    training episodes driven under the same limit: a block with at most ``raise_below`` of
    its episodes ended off the road (or turned across it: a crash,
    ``training.speed_limit.CRASHES``), driven at a mean speed of at least
    ``min_speed_share`` of the limit, raises it by ``step_kmh`` (to ``max`` at most); a
    block with at least ``lower_above`` of them crashed lowers it by ``step_kmh`` (to
    ``start`` at least); any other block holds it. Each judgement starts a new block.
    Why: under a fixed schedule four seeds of six rode the limit into crashes as soon as
    it passed 100 km/h and the schedule kept raising it (results/README.md); here a seed
    that crashes at a speed stays below it until it drives there, and a seed that drives
    far below the limit (it has not used the one it has) does not get a higher one.
    A budget change (``scaled_to``) leaves it as it is: it counts episodes, not a share of
    the run.
    """

    kind: Literal["earned"]
    start: Annotated[float, Field(gt=0)]
    max: Annotated[float, Field(gt=0)]
    step_kmh: Annotated[float, Field(gt=0)] = 10.0
    episodes: Annotated[int, Field(gt=0)] = 10
    raise_below: Annotated[float, Field(ge=0, le=1)] = 0.2
    lower_above: Annotated[float, Field(ge=0, le=1)] = 0.5
    min_speed_share: Annotated[float, Field(ge=0, le=1)] = 0.6

    @model_validator(mode="after")
    def _ordered(self) -> EarnedSpeedLimit:
        if self.max < self.start:
            raise ValueError(f"max = {self.max!r} is below start = {self.start!r}: the "
                             "earned limit rises from start to max")
        if self.lower_above <= self.raise_below:
            raise ValueError(f"lower_above = {self.lower_above!r} must be above raise_below "
                             f"= {self.raise_below!r} (shares of a block's episodes that "
                             "crashed)")
        return self

    def judge(self, limit: float, crashes: int, episodes: int, mean_speed_kmh: float) -> float:
        """The limit after a block of ``episodes`` episodes under ``limit``, ``crashes`` of
        them crashed, at a mean speed of ``mean_speed_kmh``."""
        share = crashes / episodes
        if share <= self.raise_below and mean_speed_kmh >= self.min_speed_share * limit:
            return min(limit + self.step_kmh, self.max)
        if share >= self.lower_above:
            return max(limit - self.step_kmh, self.start)
        return limit


def _scaled_schedule(value: Any, f: float) -> Any:
    """A scheduled knob's JSON form with its episode (or step) axis compressed by ``f``
    (``RunConfig.scaled_to``); a number or None as it is."""
    if isinstance(value, dict) and value.get("kind") == "linear":
        value["episodes"] = max(1, int(round(value["episodes"] * f)))
    elif isinstance(value, dict) and value.get("kind") == "stepwise":
        marks: list[list[float]] = []
        for episode, v in value["steps"]:
            e = int(round(episode * f))
            marks.append([max(e, int(marks[-1][0]) + 1) if marks else e, v])
        value["steps"] = marks
    return value


# --------------------------------------------------------------------------- run parts


class EpisodeSchedule(_Strict):
    """Maximum episode length in control steps.

    ``constant``: every episode is cut at ``max_steps`` (the paper's default: 2000).
    ``growing``: episode ``k`` (0-based) is cut at ``min(start + increment * k, cap)``
    (the paper's Figure 4: start 1500, +10 per episode).
    """

    kind: Literal["constant", "growing"] = "constant"
    max_steps: Annotated[int, Field(gt=0)] = 2000
    start: Annotated[int, Field(gt=0)] = 1500
    increment: Annotated[int, Field(ge=0)] = 10
    cap: Annotated[int, Field(gt=0)] | None = None

    def limit(self, episode: int) -> int:
        if self.kind == "constant":
            return self.max_steps
        n = self.start + self.increment * max(episode, 0)
        return min(n, self.cap) if self.cap is not None else n


class Termination(_Strict):
    """When the trainer ends an episode early (besides the step limit).

    ``turned_deg``: car heading more than this many degrees from the track axis
    (the paper: 90); ``None`` disables it. ``off_road``: end when ``|trackPos| > 1``.
    ``no_progress_steps``/``no_progress_m``: end when the car raced less than
    ``no_progress_m`` metres over the last ``no_progress_steps`` control steps.
    """

    turned_deg: Annotated[float, Field(gt=0, le=180)] | None = 90.0
    off_road: bool = False
    no_progress_steps: Annotated[int, Field(gt=0)] | None = None
    no_progress_m: Annotated[float, Field(ge=0)] = 1.0


class Sensors(_Strict):
    """Which sensors form the agent's observation vector (paper section 4.3).

    ``mask``: ``all`` (29 dims), ``even`` (range finders 0,2,..,18, no wheelSpinVel:
    16 dims), ``odd`` (range finders 1,3,..,17, no wheelSpinVel: 15 dims) or
    ``custom`` (``fields`` and ``track_indices`` say what is kept); the masks are defined
    in ``torcs_lab.common.sensors``.
    ``angles``: the 19 range-finder angles in degrees sent in the SCR handshake.
    """

    mask: Literal["all", "even", "odd", "custom"] = "all"
    fields: list[Literal["angle", "track", "trackPos", "speedX", "speedY", "speedZ",
                         "wheelSpinVel", "rpm"]] | None = None
    track_indices: list[Annotated[int, Field(ge=0, lt=N_RANGE_FINDERS)]] | None = None
    angles: list[Annotated[float, Field(ge=-180, le=180)]] = list(DEFAULT_ANGLES)

    @model_validator(mode="after")
    def _valid_selection(self) -> Sensors:
        select_sensors(self.mask, self.fields, self.track_indices)  # raises ValueError
        if len(self.angles) != N_RANGE_FINDERS:
            raise ValueError(f"sensors.angles needs exactly {N_RANGE_FINDERS} angles")
        return self

    def selection(self) -> tuple[list[str], list[int]]:
        """(kept fields, kept range-finder indices), see ``select_sensors``."""
        return select_sensors(self.mask, self.fields, self.track_indices)


# The literal lists above must name exactly the shared vocabulary (checked at import).
assert Sensors.model_fields["mask"].annotation.__args__ == MASKS  # type: ignore[union-attr]
assert Sensors.model_fields["fields"].annotation.__args__[0].__args__[0].__args__ == \
    OBSERVATION_FIELDS  # type: ignore[union-attr]


class Reward(_Strict):
    """Weights of the reward of Ganesh et al. (paper section 4.4), per control step:

    ``R = speed * Vx cos(theta) - lateral * |Vx sin(theta)| - center * |Vx| * |trackPos|``

    Each weight is a number or a schedule over episodes. ``units``: the unit of
    ``Vx`` in the formula (``kmh`` as the SCR protocol reports it, or ``ms``).

    Beyond the paper (off by default; see ``torcs_lab.training.reward``): ``progress``
    rewards the speed along the track (metres of ``distRaced`` gained per second, in
    ``units``), which does not care where across the road the car is; ``offroad``
    penalises ``|Vx|`` while ``|trackPos| > 1``; ``scale`` multiplies the whole reward;
    ``center_band``: the centre term counts ``|trackPos|`` only beyond this band around the
    centre line (``max(0, |trackPos| - center_band)``), so a car may use that much of the
    road's half-width for a racing line at no cost (0: the paper's penalty); ``steer``: a
    steering cost, ``- steer * |Vx| * u^2`` with ``u`` the steer action in [-1, 1], which
    prices sawing at the wheel at speed and leaves the small steers of fast corners almost
    free (0: none).
    """

    speed: Scheduled = 1.0
    lateral: Scheduled = 1.0
    center: Scheduled = 1.0
    units: Literal["kmh", "ms"] = "kmh"
    progress: Scheduled = 0.0
    offroad: Scheduled = 0.0
    scale: Annotated[float, Field(gt=0)] = 1.0
    center_band: Annotated[float, Field(ge=0, lt=1)] = 0.0
    steer: Scheduled = 0.0

    _added_fields = frozenset({"progress", "offroad", "scale", "center_band", "steer"})


def _per_dim_list(v: object) -> object:
    """``theta``/``mu``/``sigma``: one number stands for one value for every action dim."""
    return [v] if isinstance(v, int | float) and not isinstance(v, bool) else v


PerDim = Annotated[list[float], BeforeValidator(_per_dim_list), Field(min_length=1)]


class NoiseConfig(_Strict):
    """Exploration noise of the DDPG agent.

    ``kind``: ``ou`` (Ornstein-Uhlenbeck per action dim), ``gaussian`` (N(0, sigma) per dim,
    independent across steps) or ``param`` (adaptive parameter-space noise, Plappert et al.
    2017). ``theta``/``mu``/``sigma``: one value per action dim (steer, accel, brake), or one
    value for all dims; noise is in the env's action units. ``dt``: OU time step. The
    action-noise scale decays linearly from 1 to ``floor`` over ``decay_steps`` env steps
    (``decay_steps=0``: at ``floor`` from the start); ``floor`` is one number for every
    action dim, or one per dim (e.g. ``[0.3, 0.3, 1.0]``: the brake's noise never decays,
    so a policy that holds the brake against full throttle still sees what less brake
    does). ``param_*``: initial weight-noise std,
    target distance in action space, and how many updates between two adaptations of the
    weight-noise std.
    """

    kind: Literal["ou", "gaussian", "param"] = "ou"
    theta: PerDim = [0.6, 1.0, 1.0]
    mu: PerDim = [0.0, 0.5, -0.1]
    sigma: Annotated[PerDim, AfterValidator(_non_negative)] = [0.3, 0.1, 0.05]
    dt: Annotated[float, Field(gt=0)] = 1.0
    decay_steps: Annotated[int, Field(ge=0)] = 100_000
    floor: Annotated[float, Field(ge=0, le=1)] | Annotated[
        list[Annotated[float, Field(ge=0, le=1)]], Field(min_length=1)] = 0.0
    param_initial_std: Annotated[float, Field(gt=0)] = 0.1
    param_target_distance: Annotated[float, Field(gt=0)] = 0.2
    param_adapt_every: Annotated[int, Field(gt=0)] = 50

    def per_dim(self, name: str, action_dim: int) -> list[float]:
        """``theta``/``mu``/``sigma`` broadcast to ``action_dim`` values."""
        v = list(getattr(self, name))
        if len(v) == 1:
            return v * action_dim
        if len(v) != action_dim:
            raise ValueError(f"agent.noise.{name} has {len(v)} values; the action space has "
                             f"{action_dim} dims (give 1 or {action_dim} values)")
        return v

    def floors(self, action_dim: int) -> list[float]:
        """``floor`` broadcast to ``action_dim`` values."""
        if isinstance(self.floor, list):
            return self.per_dim("floor", action_dim)
        return [self.floor] * action_dim

    def scale(self, step: int, floor: float | None = None) -> float:
        """Action-noise scale after ``step`` env steps: linear from 1 to ``floor`` (this
        config's, a single number, unless given: one dim's of :meth:`floors`)."""
        if floor is None:
            if isinstance(self.floor, list):
                raise ValueError("agent.noise.floor is per action dim: pass one dim's floor")
            floor = self.floor
        if self.decay_steps == 0:
            return floor
        frac = min(max(step, 0) / self.decay_steps, 1.0)
        return 1.0 - (1.0 - floor) * frac


class CrashReplay(_Strict):
    """A replay memory of the moments before each crash, drawn into every minibatch
    (``AgentConfig.crash_replay``; beyond the paper, off by default).

    When a training episode ends terminated (off the road, turned around, stuck: nothing to
    bootstrap from), its last ``window`` steps' replay rows are also copied into a second
    ring of ``size`` rows, which keeps them until newer crashes overwrite them, and
    ``share`` of each minibatch's rows (rounded, at least one) is drawn uniformly from that
    ring; the rest uniformly from the ordinary replay, as before. Why: a driver that laps
    crashes in a few of its episodes, so the rows that price a corner taken too fast are
    ~0.1 % of a uniform draw, and fewer each time it improves; the critic then values the
    speeds it no longer sees crash (the beyond runs' late arc into crashes). A uniform draw
    from a stratum is a fixed, uncorrected bias towards those states (prioritised replay,
    Schaul et al. 2016, weights its draws by TD error and corrects them; this does neither).

    ``follow`` (episodes; off by default): the share follows the run's recent crashes,
    ``share`` times the fraction of the last ``follow`` training episodes that ended
    terminated (rounded, so none at all once they stop crashing). Why: a fixed share keeps
    drawing the old crashes of a driver that has stopped crashing; following them, the
    memory weighs in when the driver crashes and fades when it drives (docs/agent.md says
    what it did in the beyond runs).
    """

    _added_fields = frozenset({"follow"})

    share: Annotated[float, Field(gt=0, lt=1)] = 0.25
    window: Annotated[int, Field(gt=0)] = 20
    size: Annotated[int, Field(gt=0)] = 20_000
    follow: Annotated[int, Field(gt=0)] | None = None

    def rows(self, batch_size: int) -> int:
        """How many of a ``batch_size`` minibatch's rows come from the crash memory (the
        most, with ``follow``: when every recent episode crashed)."""
        return min(max(1, round(self.share * batch_size)), batch_size - 1)

    def rows_following(self, batch_size: int, crash_rate: float) -> int:
        """With ``follow``: the rows drawn from the memory when ``crash_rate`` (0 to 1) of
        the recent training episodes ended terminated."""
        return min(round(self.share * crash_rate * batch_size), self.rows(batch_size))


class AgentConfig(_Strict):
    """DDPG hyperparameters (paper sections 2-3); the defaults are the paper's.

    ``actor_hidden``: widths of the actor's normalised hidden layers (paper: 300, 400).
    ``critic_hidden``: the critic's hidden widths; the actions join at the second layer
    (paper: 300, 600), so at least two are needed. ``activation``: hidden activation of both
    networks. ``norm``: normalisation of the actor's hidden layers (``layer``, ``batch``,
    ``none``; the critic follows the paper and has none unless ``critic_norm``).
    ``final_init``: output layers are initialised uniform in +-final_init.
    ``weight_decay``: L2 on the critic (Adam).
    ``warmup_steps``: env steps collected before the first gradient update.
    ``gamma``: the discount per decision, so its horizon, ~1 / (1 - gamma) decisions, is a
    time only together with the control rate: the paper's 0.99 at 50 Hz looks ~2 s ahead,
    the same 0.99 at 10 Hz ~10 s (``control_hz``; the beyond experiment's gamma variants).

    TD3's three changes to DDPG (Fujimoto et al. 2018, "Addressing Function Approximation
    Error in Actor-Critic Methods"), beyond the paper and off by default. Any of them on
    runs the agent on the autograd update (the fused and native ones are DDPG only).

    ``twin_critics``: a second critic (with its own target and optimiser) is trained on the
    same TD target, and that target takes the smaller of the two target critics' values:
    one critic's errors are maximised by the actor and bootstrapped into themselves, which
    biases Q upwards; the minimum of two independently initialised critics counters that.
    The actor still ascends critic 1 only.
    ``policy_delay``: the actor and all target networks are updated only every
    ``policy_delay`` critic updates (TD3: 2), so that the policy follows a critic whose
    error has had a few steps to shrink, and the targets move more slowly.
    ``target_noise`` / ``target_noise_clip``: target policy smoothing. The target actor's
    action in the TD target gets N(0, target_noise) noise, clipped to +-target_noise_clip,
    then clipped to the action bounds (TD3: 0.2 and 0.5 for actions in +-1), so that the
    target averages Q over a small neighbourhood of the action instead of trusting a
    narrow peak of the critic. Both are in the env's action units, per action dim, like
    the exploration noise (TORCS: steer in +-1, accel and brake in [0, 1]).

    ``preact_penalty``: beyond the paper, off by default. The actor's loss gets
    ``preact_penalty * mean over the batch of sum_j u_j^2``, u the pre-activations of its
    bounded outputs (the argument of tanh). Without it an output can drift deep into
    saturation (u ~ 10-40: tanh' ~ 1e-8), where dQ/da no longer reaches the actor and that
    action is frozen for good (measured: the pedal of the beyond runs that never learned to
    brake). The penalty's gradient, 2 * preact_penalty * u per row, pulls u back to where
    the critic's gradient flows; rlkit calls it ``policy_pre_activation_weight``. Its size is
    relative to dQ/da, i.e. to the reward's scale.

    ``n_step``: beyond the paper, 1 (off) by default. Each stored transition carries the
    discounted sum of the next ``n_step`` rewards and the state ``n_step`` steps later, and
    the TD target bootstraps with ``gamma ** n_step``: a value (the cost of a corner taken
    too fast) reaches the states that caused it in 1/n of the updates (Sutton 1988; D4PG and
    Rainbow use 3-5). The return is not corrected for the replay's older policies: a bias
    that grows with n. A terminated episode's last n-1 transitions are stored with the
    rewards up to its end (nothing to bootstrap from); a truncated one's last n-1 are
    dropped, as their shorter return would need a bootstrap discount of ``gamma ** k``.

    ``inverting_gradients``: beyond the paper, off by default. The actor's outputs are
    clipped into their bounds instead of squashed by tanh / sigmoid, and the actor's
    gradient through them is inverted at the bounds (Hausknecht & Stone 2016, "Deep
    reinforcement learning in parameterized action space"): dQ/da pushing an output up is
    scaled by (1 - u) / 2, pushing it down by (u + 1) / 2, u the output in [-1, 1] units, so
    the step shrinks near the bound it heads for and turns back beyond it. A squashed
    output can saturate (tanh' ~ 0, the action frozen for good: the beyond seed that held
    both pedals from 10,000 steps on); a clipped one cannot stay out of range.
    """

    gamma: Annotated[float, Field(ge=0, le=1)] = 0.99
    tau: Annotated[float, Field(gt=0, le=1)] = 0.001
    actor_lr: Annotated[float, Field(gt=0)] = 1e-4
    critic_lr: Annotated[float, Field(gt=0)] = 1e-3
    batch_size: Annotated[int, Field(gt=0)] = 32
    buffer_size: Annotated[int, Field(gt=0)] = 100_000
    warmup_steps: Annotated[int, Field(ge=0)] = 1_000
    actor_hidden: Annotated[list[Annotated[int, Field(gt=0)]], Field(min_length=1)] = [300, 400]
    critic_hidden: Annotated[list[Annotated[int, Field(gt=0)]], Field(min_length=2)] = [300, 600]
    """At least two widths: the actions join at the critic's second layer."""
    activation: Literal["relu", "selu", "tanh", "elu"] = "relu"
    norm: Literal["layer", "batch", "none"] = "layer"
    final_init: Annotated[float, Field(gt=0)] = 3e-3
    weight_decay: Annotated[float, Field(ge=0)] = 0.0
    noise: NoiseConfig = NoiseConfig()
    twin_critics: bool = False
    policy_delay: Annotated[int, Field(ge=1)] = 1
    target_noise: Annotated[float, Field(ge=0)] = 0.0
    target_noise_clip: Annotated[float, Field(ge=0)] = 0.5
    preact_penalty: Annotated[float, Field(ge=0)] = 0.0
    n_step: Annotated[int, Field(ge=1, le=100)] = 1
    inverting_gradients: bool = False
    lr_decay_to: Annotated[float, Field(gt=0, le=1)] = 1.0
    """Beyond the paper, 1 (constant learning rates) by default: both learning rates fall
    linearly with the run's steps, from ``actor_lr`` / ``critic_lr`` at step 0 to
    ``lr_decay_to`` times them at the run's last step (``torcs_lab.training.parts.lr_scale``),
    so the policy that ends the run has stopped moving far between evaluations."""
    actor_average_updates: Annotated[int, Field(ge=0)] = 0
    """Beyond the paper, 0 (off) by default: the deterministic policy (every evaluation, the
    run's checkpoints as drivers, exported agent files, ``drive``) is an exponential moving
    average of the actor's weights, moved 1/N of the way to the actor after each update, so
    it averages the last ~N updates (Polyak-Ruppert averaging; Nikishin et al. 2018,
    "Improving stability in deep reinforcement learning with weight averaging"). Training
    (exploration, the critic's and actor's updates) uses the actor as before: a run with it
    trains bitwise as the same run without it and differs only in what is evaluated. Why:
    the beyond runs' actors drive, then forget, between evaluations 30,000 updates apart."""

    critic_norm: Literal["none", "layer"] = "none"
    """Beyond the paper, ``none`` by default: ``layer`` puts a LayerNorm after each of the
    critic's hidden Linear layers, before the activation (runs on the autograd update). The
    features that reach Q's output layer then have a fixed norm, so Q is bounded by that
    layer's weights and cannot grow without limit for states and actions the replay does not
    hold (Ball et al. 2023, "Efficient online reinforcement learning with offline data";
    Nauman et al. 2024 on overestimation and plasticity). Why: the beyond runs' actors speed
    up until they leave the road, as if the critic valued speeds it has not seen crash."""
    crash_replay: CrashReplay | None = None
    """Beyond the paper, off by default: the moments before each crash kept in a replay of
    their own and drawn into every minibatch (:class:`CrashReplay`)."""

    _added_fields = frozenset({"twin_critics", "policy_delay", "target_noise",
                               "target_noise_clip", "preact_penalty", "n_step",
                               "inverting_gradients", "lr_decay_to", "actor_average_updates",
                               "critic_norm", "crash_replay"})

    @property
    def td3(self) -> bool:
        """Whether any of TD3's options is on (they need the autograd update)."""
        return self.twin_critics or self.policy_delay > 1 or self.target_noise > 0


class RunConfig(_Strict):
    """Everything one training run needs. Defaults reproduce the paper's baseline."""

    tracks: list[str] = ["g-track-1"]
    eval_tracks: list[str] = []
    steps: Annotated[int, Field(gt=0)] = 5_000_000
    seed: int = 0
    control_hz: Annotated[float, Field(gt=0, le=50)] = 50.0
    pedals: Pedals = "separate"
    """The agent's action: ``separate`` (the paper's steer, accel, brake) or ``one`` (steer
    and one pedal axis in [-1, 1], throttle above 0 and brake below; the noise settings
    then have 2 values per dim: steer, pedal). See ``torcs_lab.common.control``."""
    full_lock_kmh: Annotated[float, Field(gt=0)] | None = None
    """A steering limit that falls with the speed: above this speed a steer action of +-1
    is ``(full_lock_kmh / speed) ** 2`` of the lock (``common.control.steer_scale``).
    None: +-1 is the full lock at every speed (the paper's action)."""
    speed_limit_kmh: Scheduled | EarnedSpeedLimit | None = None
    """Beyond the paper, None (no limit: the paper's car) by default: a rev limiter on the
    throttle. At or above this forward speed (``speedX``) the car gets no throttle; the brake
    and the steer are the agent's as ever (``common.control.limited_accel``). A number, or a
    schedule over episodes or steps (``scheduled_value``) read at each training episode's
    start, so the limit can rise over the run; a periodic evaluation, and the agent file of a
    checkpoint, drive under the limit of the last training episode before them (the one the
    agent was trained under; ``training.checkpoints.trained_speed_limit``). Why:
    the agents learn to drive every track at 60-85 km/h in their first 30,000-90,000 steps,
    then speed up to 115-150 km/h and crash in corners they have not learnt to brake for
    (results/README.md); a limit that rises over training lets the agent learn to drive, and
    brake for the corners, at each speed before it can go faster. Or a limit the agent
    earns (``EarnedSpeedLimit``: ``{kind = "earned", start, max, ...}``), raised when it
    drives at the one it has and lowered when it crashes. The scripted warm-up and lead-in
    drive under the same limit; each episode's limit is stored with it
    (``episodes.speed_limit_kmh``)."""
    car: str = "car1-trb1"
    scripted_warmup_steps: Annotated[int, Field(ge=0)] = 0
    """The run's first episodes, up to this many env steps, are driven by the scripted
    driver (a target speed per episode, braking above it) instead of the agent; their
    transitions fill the replay like the agent's own (``torcs_lab.training.warmup``)."""
    observation_noise: Annotated[float, Field(ge=0)] = 0.0
    """Beyond the paper, 0 (off) by default: in training episodes every dim of the agent's
    observation vector (scaled as ``torcs_lab.agent.observation`` says: range finders / 200
    m, speeds / 300 km/h, ...) gets independent N(0, observation_noise) noise, drawn from
    the run's generator, and the replay stores what the agent saw. Noisy sensors as a
    regulariser against fitting the five training tracks' exact readings (the SCR
    championship's servers add sensor noise too); evaluations and ``drive`` see clean
    sensors."""
    mirror_replay: bool = False
    """Beyond the paper, off by default: every transition is stored twice in the replay,
    as driven and mirror-wise (left and right swapped: angle, trackPos, speedY and steer
    change sign, the range finders and the left and right wheels swap;
    ``ObservationBuilder.mirror``), a transition of the mirrored track with the same
    reward. The five training tracks then teach each corner in both directions. The
    replay holds half as many steps: raise ``agent.buffer_size`` to keep its window."""
    random_start: Annotated[float, Field(ge=0, le=1)] = 0.0
    """Beyond the paper, 0 (off) by default: the probability that a training episode starts
    along the lap instead of on the grid. The scripted driver takes the car from the grid
    to a distance drawn uniformly over the lap and the agent takes over there; those
    lead-in steps are not in the budget, the replay or the episode's numbers
    (``torcs_lab.training.lead_in``). So every corner of the training tracks is seen, not
    only the first ones that an early-ended episode reaches; evaluations start on the grid."""
    episode: EpisodeSchedule = EpisodeSchedule()
    termination: Termination = Termination()
    sensors: Sensors = Sensors()
    reward: Reward = Reward()
    agent: AgentConfig = AgentConfig()
    checkpoint_every: Annotated[int, Field(gt=0)] = 50
    """Checkpoint every N episodes (and always at the end of the run)."""
    eval_laps: Annotated[int, Field(gt=0)] = 1
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    eval_every: Annotated[int, Field(gt=0)] | None = None
    """Every this many training steps (at the end of the episode that crosses the mark) the
    deterministic policy drives each of ``eval_tracks`` for ``eval_laps`` laps; the drives
    are stored as evaluations with their step. ``None``: only ``torcs-lab evaluate``."""
    eval_train_tracks: bool = False
    """The periodic evaluation also drives the training tracks."""

    schedule_scale: Annotated[float, Field(gt=0)] = 1.0
    """How much the episode schedules were compressed when ``--steps`` changed the budget
    the experiment was written for (see ``scaled_to``); 1.0 when it did not."""

    _added_fields = frozenset({"eval_every", "eval_train_tracks", "schedule_scale", "pedals",
                                "scripted_warmup_steps", "full_lock_kmh",
                                "observation_noise", "mirror_replay", "random_start",
                                "speed_limit_kmh"})

    @field_validator("speed_limit_kmh")
    @classmethod
    def _positive_speed_limit(cls, v: Scheduled | EarnedSpeedLimit | None
                              ) -> Scheduled | EarnedSpeedLimit | None:
        if v is None or isinstance(v, EarnedSpeedLimit):  # its fields are validated there
            return v
        if isinstance(v, LinearSchedule):
            values = [("start", v.start), ("end", v.end)]
        elif isinstance(v, StepwiseSchedule):
            values = [(f"steps[{i}] (at {at})", x) for i, (at, x) in enumerate(v.steps)]
        else:
            values = [("", v)]
        for where, x in values:
            if not (math.isfinite(x) and x > 0):
                name = f"speed_limit_kmh {where}".rstrip()
                raise ValueError(f"{name} = {x!r}: every value of the speed limit must be a "
                                 "positive speed in km/h (leave speed_limit_kmh out for no "
                                 "limit)")
        return v

    @model_validator(mode="after")
    def _noise_fits_the_action(self) -> RunConfig:
        layout = action_layout(self.pedals)
        for name in ("theta", "mu", "sigma", "floor"):
            value = getattr(self.agent.noise, name)
            n = len(value) if isinstance(value, list) else 1
            if n not in (1, layout.dim):
                raise ValueError(
                    f"agent.noise.{name} has {n} values; pedals = {self.pedals!r} makes the "
                    f"action ({', '.join(layout.names)}): give 1 or {layout.dim} values")
        return self

    @model_validator(mode="after")
    def _mirror_is_possible(self) -> RunConfig:
        if self.mirror_replay:
            s = self.sensors
            mirror_map(observation_names(s.mask, s.fields, s.track_indices), s.angles)
        return self

    @field_validator("tracks")
    @classmethod
    def _some_tracks(cls, v: list[str]) -> list[str]:
        if not v:
            raise ValueError("a run needs at least one training track")
        return v

    @field_validator("control_hz")
    @classmethod
    def _divides_50(cls, v: float) -> float:
        action_repeat(v)  # raises ValueError unless control_hz divides 50
        return v

    def speed_limit_at(self, episode: int, step: int) -> float | None:
        """The speed limit (km/h) of the (0-based) ``episode`` that starts at the run's env
        step ``step`` (``speed_limit_kmh``); None: no limit. An earned limit depends on how
        the episodes before went, which only the trainer knows
        (``training.speed_limit.SpeedLimit``): here it is its ``start``."""
        if self.speed_limit_kmh is None:
            return None
        if isinstance(self.speed_limit_kmh, EarnedSpeedLimit):
            return self.speed_limit_kmh.start
        return scheduled_value(self.speed_limit_kmh, episode, step)

    def final_speed_limit(self) -> float | None:
        """The speed limit at the run's end: a stepwise schedule's value at ``steps`` (or
        its last over episodes), a linear one's ``end``, an earned one's ``start`` (what it
        reached is in the checkpoints); None: no limit."""
        return self.speed_limit_at(sys.maxsize, self.steps)

    @property
    def action_repeat(self) -> int:
        """Robot ticks (0.02 s each) per control step."""
        return action_repeat(self.control_hz)

    def scaled_to(self, steps: int) -> RunConfig:
        """This config at a budget of ``steps`` control steps, its schedules rescaled.

        The experiments' schedules are written for their budget (the paper's: 5M steps);
        at 3 % of it, unscaled, they barely move. The rule compresses the episode axis of
        every schedule by ``f = steps / self.steps``, which keeps each schedule's start
        and end point at the end of the budget (exactly so when every episode runs to its
        limit):

        - a growing episode keeps its ``start`` and ``cap`` and grows by
          ``increment / f`` per episode;
        - a linear schedule over ``episodes`` episodes runs over ``episodes * f``;
        - a stepwise schedule's marks (episodes, or steps with ``per = "step"``) are
          multiplied by ``f`` (rounded, and kept strictly increasing by moving a mark that
          lands on its predecessor one on).

        The schedules are the reward's weights and ``speed_limit_kmh``.

        ``eval_every`` is scaled by ``f`` too, so a run has as many evaluation points at any
        budget. Constant episode lengths, the exploration noise (its decay is in steps and the
        agent's own), the replay buffer and warm-up are left as they are. ``f`` is stored
        as ``schedule_scale`` (multiplied into an earlier one).
        """
        if steps == self.steps:
            return self
        f = steps / self.steps
        data = self.model_dump(mode="json")
        data["steps"] = steps
        data["schedule_scale"] = self.schedule_scale * f
        if self.eval_every is not None:
            data["eval_every"] = max(1, int(round(self.eval_every * f)))
        ep = data["episode"]
        if ep["kind"] == "growing":
            ep["increment"] = int(round(ep["increment"] / f))
        reward = data["reward"]
        for key, value in reward.items():
            reward[key] = _scaled_schedule(value, f)
        data["speed_limit_kmh"] = _scaled_schedule(data["speed_limit_kmh"], f)
        return RunConfig.model_validate(data)

    def to_json(self) -> str:
        """Sorted-key JSON of the config's identity (what the hash is taken of)."""
        return json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))

    def config_hash(self) -> str:
        """Stable hash of the resolved config (sha256 of sorted-key JSON, 16 hex digits)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]
