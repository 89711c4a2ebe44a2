"""The example in the CISPPO docstring runs as written (sizes made small) and what it claims
holds: training in chunks is the same as training at once."""

from __future__ import annotations

import textwrap

import torch as th

from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from plantsim.cstr import CSTR_SPEC
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch
from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set


def _docstring_example() -> str:
    doc = CISPPO.__doc__ or ""
    head, _, rest = doc.partition("Example")
    assert rest, "CISPPO's docstring has an example"
    lines = rest.split("\n")[1:]
    body = []
    for line in lines:
        if not line.strip():
            break
        body.append(line)
    return textwrap.dedent("\n".join(body))


def test_cisppo_docstring_example_runs_and_chunks_equal_one_run() -> None:
    code = _docstring_example()
    # the example passes the loaded set itself (an InvariantSet) to the env
    assert "CISVecEnv(cstr_batch(10), cis)" in code
    small = code.replace("1000", "20").replace("500", "10")
    cis = compute_invariant_set(
        CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,), outer=False)
    )
    scope = {
        "CISPPO": CISPPO,
        "CISVecEnv": CISVecEnv,
        "cstr_batch": cstr_batch,
        "CSTR_SPEC": CSTR_SPEC,
        "PPOConfig": PPOConfig,
        "cis": cis,
    }
    # CISPPO.train sets torch to one thread, and SB3's initial weights depend on the thread
    # count (orthogonal init); build both agents under the same count, as the studies do
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        exec(compile(small, "CISPPO docstring", "exec"), scope)
        once = CISPPO(CISVecEnv(cstr_batch(10), cis), CSTR_SPEC, PPOConfig(episodes=20))
        once.train(20)
    finally:
        th.set_num_threads(threads)
    chunked = scope["agent"]
    assert isinstance(chunked, CISPPO) and chunked.episodes_done == 20
    assert chunked.episode_scores == once.episode_scores
    assert chunked.parameters_digest() == once.parameters_digest()
