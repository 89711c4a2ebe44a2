"""The CSTR's C checks (:mod:`controllers._robust_fast`): the optional extension, its constants.

``controllers/_robust_fast.c`` is a line-by-line transcription of the numpy reference for the
paper's CSTR — the sound check's enclosure, the closed form, the DP5 sensitivity — tested against
it row by row (margins to 1e-12, identical decisions, rejections and worst ``w``). The extension
is optional (:mod:`plantsim.native`): where it was not built the checks run their numpy code with
the same decisions, and the linearizers that have no numpy form are refused.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim import native
from plantsim.cstr import CSTRParameters
from plantsim.invariance import CISConfig
from plantsim.invariance.settings import enclosure_constants
from plantsim.spec import PlantSpec

# the C transcription of the CSTR's checks (controllers/_robust_fast.c), built by pip if it can
# be (optional: without it every check runs its numpy code; plantsim.native)
_robust_fast = native.optional("controllers._robust_fast")

__all__: list[str] = []


def c_built() -> bool:
    """Whether the extension is built (and not hidden by ``PLANTSIM_NATIVE_DISABLE``)."""
    return _robust_fast is not None


def _is_c_cstr(spec: PlantSpec) -> bool:
    """Whether the C transcription applies: built, and the CSTR's shapes."""
    return _robust_fast is not None and (spec.n_x, spec.n_u, spec.n_w) == (2, 1, 2)


def _c_model(
    params: CSTRParameters,
    spec: PlantSpec,
    config: CISConfig,
    A: NDArray[np.float64],
    b: NDArray[np.float64],
) -> Any:
    """Pack the constants of :mod:`controllers._robust_fast` (the CSTR, the boxes, the enclosure
    settings, the scaled facets ``A x <= b``), computed with the numpy code's expressions."""
    p = params
    h, *rest = enclosure_constants(spec, config)
    floats = np.concatenate(
        [
            [
                p.k0,
                p.E_R,
                p.q / p.V,
                p.cAf,
                p.Tf,
                p.minus_dH / (p.rho * p.cp),
                p.UA / (p.V * p.rho * p.cp),
                0.5 * p.E_R,
                (0.5 - math.sqrt(3.0) / 6.0) * p.E_R,
            ],
            h,
            [spec.dt],
            *rest,
        ]
    ).astype(np.float64)
    return _robust_fast.make(
        floats, np.ascontiguousarray(A, np.float64), np.ascontiguousarray(b, np.float64)
    )
