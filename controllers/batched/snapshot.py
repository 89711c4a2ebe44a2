"""A :class:`~controllers.batched.BatchedPPO`'s snapshot as plain data, and its checked restore.

:func:`take_snapshot` writes everything a trainer needs to continue exactly — weights, Adam
moments, reward statistics, random streams, scores and the env's state — as dicts, lists,
numbers and numpy arrays only (no pickle needed to read it back); :func:`restore_snapshot`
checks every entry against the trainer's own before it changes anything.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from controllers.batched.vec_env import ConcatVecEnv, base_env
from plantsim.envs import CISVecEnv
from plantsim.errors import ConfigError
from plantsim.transitions import InitialStates

if TYPE_CHECKING:
    from controllers.batched.trainer import BatchedPPO

__all__ = ["env_parts", "restore_snapshot", "take_snapshot"]


_SNAPSHOT_FORMAT = 2
"""Format of :func:`take_snapshot`'s snapshots (plain data and numpy arrays only); a snapshot
of another format is refused."""
_SCALES = ("returns", "mean", "var", "count")
"""The reward-scale arrays of :class:`~controllers.reward_scale.ReturnScale` a snapshot holds."""
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
"""numpy bit generators an initial-state sampler's stream may be restored as."""


def _entry(d: Any, key: Any, kind: type, where: str = "") -> Any:
    """``d[key]``, which must be a ``kind`` (an ``int`` is never a ``bool`` here)."""
    try:
        value = d[key]
    except (KeyError, IndexError, TypeError):
        raise ConfigError(f"snapshot entry {where}[{key!r}] is missing") from None
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must be a {kind.__name__}, got {type(value).__name__}"
        )
    return value


def _like(d: Any, key: Any, ref: NDArray[Any], where: str = "") -> NDArray[Any]:
    """A writable copy of the array ``d[key]``, which must have ``ref``'s shape and dtype."""
    a = _entry(d, key, np.ndarray, where)
    if a.shape != ref.shape or a.dtype != ref.dtype:
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must be an array of shape {ref.shape} and dtype "
            f"{ref.dtype}, got {a.shape} {a.dtype}"
        )
    return np.array(a, copy=True)


def _listed(d: Any, key: Any, n: int, where: str = "") -> list[Any]:
    """``d[key]``, which must be a list of ``n`` entries."""
    value = _entry(d, key, list, where)
    if len(value) != n:
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must have {n} entries, got {len(value)}"
        )
    return value


def _count(d: Any, key: str, where: str = "") -> int:
    """``d[key]``, which must be an integer >= 0."""
    value = _entry(d, key, int, where)
    if value < 0:
        raise ConfigError(f"snapshot entry {where}[{key!r}] must be >= 0, got {value}")
    return int(value)


def _number(d: Any, key: str, where: str = "") -> float:
    """``d[key]``, which must be a float (or an integer)."""
    value = d.get(key) if isinstance(d, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"snapshot entry {where}[{key!r}] must be a number, got {value!r}")
    return float(value)


def _floats(values: Any, where: str) -> list[float]:
    """``values``, which must be a list of numbers, as floats."""
    if not isinstance(values, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in values
    ):
        raise ConfigError(f"snapshot entry {where} must be a list of numbers")
    return [float(v) for v in values]


def _legacy_rng_state(r: np.random.RandomState) -> dict[str, Any]:
    """The state of a legacy ``RandomState`` (SB3's minibatch order) as plain data."""
    name, key, pos, has_gauss, cached = r.get_state(legacy=True)
    return {
        "bit_generator": str(name),
        "key": np.asarray(key, dtype=np.uint32).copy(),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached_gaussian": float(cached),
    }


def _legacy_rng_from(d: Any, where: str) -> np.random.RandomState:
    """A ``RandomState`` in the state :func:`_legacy_rng_state` described (checked)."""
    if not isinstance(d, dict) or d.get("bit_generator") != "MT19937":
        raise ConfigError(f"snapshot entry {where} must be an MT19937 state")
    key = _like(d, "key", np.zeros(624, np.uint32), where)
    pos = _count(d, "pos", where)
    has_gauss = _count(d, "has_gauss", where)
    cached = _number(d, "cached_gaussian", where)
    if pos > 624 or has_gauss > 1:
        raise ConfigError(f"snapshot entry {where} has pos {pos} / has_gauss {has_gauss}")
    r = np.random.RandomState()  # noqa: NPY002  # SB3 shuffles with the legacy API
    r.set_state(("MT19937", key, pos, has_gauss, cached))
    return r


def _sampler_state(s: InitialStates | None) -> dict[str, Any] | None:
    """An env instance's initial-state sampler as plain data (its region is the env's own)."""
    if s is None:
        return None
    return {"rng": s._rng.bit_generator.state, "block": s._block.copy(), "i": int(s._i)}


def _sampler_from(d: Any, region: Any, where: str) -> InitialStates | None:
    """The sampler :func:`_sampler_state` described, drawing from ``region`` (checked)."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ConfigError(f"snapshot entry {where} must be a sampler state or None")
    rng = d.get("rng")
    if not isinstance(rng, dict) or rng.get("bit_generator") not in _BIT_GENERATORS:
        names = ", ".join(_BIT_GENERATORS)
        raise ConfigError(f"snapshot entry {where}['rng'] must be the state of one of {names}")
    bit_generator = getattr(np.random, rng["bit_generator"])()
    try:
        bit_generator.state = rng
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise ConfigError(f"snapshot entry {where}['rng'] is not a valid state: {e}") from None
    block = _entry(d, "block", np.ndarray, where)
    if block.ndim != 2 or block.dtype != np.float64:
        raise ConfigError(f"snapshot entry {where}['block'] must be a 2-d float64 array")
    i = _count(d, "i", where)
    if i > len(block):
        raise ConfigError(f"snapshot entry {where}['i'] = {i} is past its block of {len(block)}")
    s = InitialStates(region, np.random.Generator(bit_generator))
    s._block, s._i = np.array(block, copy=True), i
    return s


def env_parts(venv: VecEnv) -> list[Any]:
    """The :class:`~plantsim.envs.CISVecEnv` parts of a trainer's env (one, or a
    :class:`~controllers.batched.ConcatVecEnv`'s), whose state a snapshot holds.

    Raises:
        ConfigError: the env is of another type.
    """
    base = base_env(venv)
    parts = base.parts if isinstance(base, ConcatVecEnv) else [base]
    if not all(isinstance(p, CISVecEnv) for p in parts):
        raise ConfigError(
            "snapshots need the env to be a CISVecEnv or a ConcatVecEnv of CISVecEnvs, got "
            f"{type(base).__name__}"
        )
    return parts


def take_snapshot(trainer: BatchedPPO) -> dict[str, Any]:
    """``trainer``'s state as plain data (:meth:`~controllers.batched.BatchedPPO.snapshot`).

    Raises:
        ConfigError: the env is of another type, or an episode is under way.
    """
    parts = env_parts(trainer.venv)
    if trainer._started and any(np.any(p._k != 0) for p in parts):
        raise ConfigError(
            "snapshot needs every env instance at the start of an episode (episodes that "
            "last one rollout and never terminate early); some are mid-episode"
        )
    opt, sc = trainer._opt, trainer._scales
    return {
        "format": _SNAPSHOT_FORMAT,
        "seeds": [int(s) for s in trainer.seeds],
        "config": repr(trainer.config),
        "flat": trainer._net.flat.detach().numpy().copy(),
        "adam": {
            "steps": int(opt.steps),
            "exp_avg": opt.exp_avg.detach().numpy().copy(),
            "exp_avg_sq": opt.exp_avg_sq.detach().numpy().copy(),
        },
        "scales": {k: getattr(sc, k).copy() for k in _SCALES},
        "gens": [g.get_state().numpy().copy() for g in trainer._gens],
        "perm": [_legacy_rng_state(r) for r in trainer._perm_rngs],
        "counts": {
            "episodes_done": int(trainer._episodes_done),
            "n_updates": int(trainer._n_updates),
            "started": bool(trainer._started),
        },
        "seconds": {
            "rollout": float(trainer.seconds_rollout),
            "update": float(trainer.seconds_update),
        },
        "scores": [[float(v) for v in x] for x in trainer.episode_scores],
        "last": {"obs": trainer._last_obs.copy(), "starts": trainer._last_starts.copy()},
        "env": [
            {
                "samplers": [_sampler_state(s) for s in p._samplers],
                "x": p._x.copy(),
                "episode_scores": [float(v) for v in p.episode_scores],
                "seeds": [None if s is None else int(s) for s in p._seeds],
            }
            for p in parts
        ],
    }


def restore_snapshot(trainer: BatchedPPO, snap: dict[str, Any]) -> None:
    """Continue ``trainer`` from ``snap`` (:meth:`~controllers.batched.BatchedPPO.restore`):
    every entry checked before anything is changed.

    Raises:
        ConfigError: ``snap`` does not fit ``trainer``, or ``trainer`` trained.
    """
    if trainer._started or trainer._episodes_done:
        raise ConfigError("restore needs a fresh trainer; this one has trained already")
    if not isinstance(snap, dict) or snap.get("format") != _SNAPSHOT_FORMAT:
        got = snap.get("format") if isinstance(snap, dict) else type(snap).__name__
        raise ConfigError(f"snapshot format {got!r} is not {_SNAPSHOT_FORMAT}")
    if snap.get("seeds") != [int(s) for s in trainer.seeds]:
        raise ConfigError(
            f"snapshot is of seeds {snap.get('seeds')}, this trainer has {trainer.seeds}"
        )
    if snap.get("config") != repr(trainer.config):
        raise ConfigError("snapshot was taken with another PPOConfig")
    parts = env_parts(trainer.venv)
    envs = _entry(snap, "env", list)
    if len(parts) != len(envs) or any(
        not isinstance(e, dict) or len(p._x) != len(_entry(e, "x", np.ndarray))
        for p, e in zip(parts, envs, strict=False)
    ):
        raise ConfigError("snapshot was taken on an env of other parts or sizes")
    S = len(trainer.seeds)
    opt, sc = trainer._opt, trainer._scales
    flat = _like(snap, "flat", trainer._net.flat.numpy())
    adam = _entry(snap, "adam", dict)
    steps = _count(adam, "steps", "adam")
    m = _like(adam, "exp_avg", opt.exp_avg.numpy(), "adam")
    v = _like(adam, "exp_avg_sq", opt.exp_avg_sq.numpy(), "adam")
    scales = _entry(snap, "scales", dict)
    sc_new = {k: _like(scales, k, getattr(sc, k), "scales") for k in _SCALES}
    gens = _listed(snap, "gens", S)
    gen_states = [
        _like(gens, i, g.get_state().numpy(), "gens") for i, g in enumerate(trainer._gens)
    ]
    perms = [_legacy_rng_from(p, f"perm[{i}]") for i, p in enumerate(_listed(snap, "perm", S))]
    counts = _entry(snap, "counts", dict)
    episodes_done = _count(counts, "episodes_done", "counts")
    n_updates = _count(counts, "n_updates", "counts")
    started = _entry(counts, "started", bool, "counts")
    seconds = _entry(snap, "seconds", dict)
    t_rollout = _number(seconds, "rollout", "seconds")
    t_update = _number(seconds, "update", "seconds")
    scores = [_floats(s, f"scores[{j}]") for j, s in enumerate(_listed(snap, "scores", S))]
    last = _entry(snap, "last", dict)
    obs = _like(last, "obs", trainer._last_obs, "last")
    starts = _like(last, "starts", trainer._last_starts, "last")
    env_new = []
    for i, (p, e) in enumerate(zip(parts, envs, strict=True)):
        where = f"env[{i}]"
        samplers = _listed(e, "samplers", len(p._x), where)
        seeds = _listed(e, "seeds", len(p._x), where)
        if not all(s is None or (isinstance(s, int) and not isinstance(s, bool)) for s in seeds):
            raise ConfigError(f"snapshot entry {where}['seeds'] must hold integers or None")
        env_new.append(
            (
                [
                    _sampler_from(s, p._rules.init_region, f"{where}['samplers'][{k}]")
                    for k, s in enumerate(samplers)
                ],
                _like(e, "x", p._x, where),
                _floats(_entry(e, "episode_scores", list, where), f"{where}['episode_scores']"),
                list(seeds),
            )
        )
    # every entry checked: apply
    trainer._net.flat.copy_(th.from_numpy(flat))
    trainer._opt.steps = steps
    trainer._opt.exp_avg.copy_(th.from_numpy(m))
    trainer._opt.exp_avg_sq.copy_(th.from_numpy(v))
    for k, a in sc_new.items():
        setattr(sc, k, a)
    for g, st in zip(trainer._gens, gen_states, strict=True):
        g.set_state(th.from_numpy(st))
    trainer._perm_rngs = perms
    trainer._episodes_done, trainer._n_updates, trainer._started = episodes_done, n_updates, started
    trainer.seconds_rollout, trainer.seconds_update = t_rollout, t_update
    trainer.episode_scores = scores
    trainer._last_obs, trainer._last_starts = obs, starts
    for p, (samplers_new, x, env_scores, seeds_new) in zip(parts, env_new, strict=True):
        p._samplers = samplers_new
        p._seeds = seeds_new
        p.plant.reset(x)  # as the env's own reset after an episode
        p._x = x
        p._k[:] = 0
        p._score[:] = 0.0
        p.episode_scores = env_scores
