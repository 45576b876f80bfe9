"""The one placement of a head: the AUTO fit on what an outside viewer sees, for every entry point.

`align` (the T.json it writes), Blender's Show Alignment, `animate --align auto`, `animate --rig`,
`solve --align auto`, `batch` and Blender's worker all place a head through `place_head` /
`resolve_placement`, so the transform an artist checks, edits or saves is the one Animate applies. Before
issue 24 `align` and Show Alignment fitted the whole head, inner shells included, and put an ICT-based
character 17.2 mm / 11.4 degrees from where `animate --align auto` put it.

`head_parts` says what the fit reads and what the network runs on (mesh/shells.py has the rule): the fit
leaves every inner part out; the network leaves them out only on a production head. The shells module
(scipy) is imported when a mesh of several shells is placed, not when this module is, so importing it
stays light for Blender's process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import headfit
from .alignment import HeadFit, Similarity, resolve_alignment
from ..mesh.region import region_weights

if TYPE_CHECKING:
    from ..mesh.shells import Shells

__all__ = ["HeadParts", "head_parts", "place_head", "resolve_placement"]


@dataclass(frozen=True)
class HeadParts:
    """What the AUTO fit reads and what the network runs on, for one mesh and region."""

    fit_weights: np.ndarray | None  # (V,) the region without the inner parts; None: the whole mesh
    network_weights: np.ndarray | None  # (V,) the region the network runs on; None: every vertex
    shells: Shells | None  # None: one shell, a skin with eyeballs only, or the pass was turned off

    def left_out(self, fitted: bool) -> str | None:
        """The report line (mesh/shells.Shells.describe) when anything was left out of what ran: the network's
        region, or the fit's when `fitted` (AUTO ran); None when nothing was."""
        s = self.shells
        if s is None or not s.inner.any() or not (fitted or s.cuts_network):
            return None
        return s.describe()


def head_parts(vertices: np.ndarray, triangles: np.ndarray, region: np.ndarray | None = None,
               inner_shells: bool = True, fitted: bool = True) -> HeadParts:
    """The fit's and the network's weights: `region` (weights or indices, mesh/region.py) times the shells'
    (mesh/shells.py); `inner_shells=False` keeps every part in both (`--keep-inner-shells`). `fitted=False`
    (no AUTO fit will read them) skips the visibility pass where the shells' areas alone rule out a production
    head: a scan's strips and specks under `--align none` cost milliseconds, not seconds."""
    weights = None if region is None else region_weights(region, len(vertices))
    if not inner_shells:
        return HeadParts(weights, weights, None)
    from ..mesh.shells import find_inner_shells, may_be_production  # scipy: only when a head is placed

    if not fitted and not may_be_production(vertices, triangles):
        return HeadParts(weights, weights, None)
    shells = find_inner_shells(vertices, triangles)
    if shells is None or not shells.inner.any():
        return HeadParts(weights, weights, shells)
    scale = 1.0 if weights is None else weights
    fit = shells.fit_mask * scale
    network = shells.network_weights * scale if shells.cuts_network else weights
    return HeadParts(fit, network, shells)


def place_head(vertices: np.ndarray, triangles: np.ndarray, region: np.ndarray | None = None, *,
               inner_shells: bool = True, parts: HeadParts | None = None) -> HeadFit:
    """The AUTO fit of a head (align/headfit.py) on what an outside viewer sees; AlignmentError when unsure."""
    parts = parts if parts is not None else head_parts(vertices, triangles, region, inner_shells)
    return headfit.fit_head(vertices, triangles, parts.fit_weights)


def resolve_placement(align: str | os.PathLike[str] | Similarity, vertices: np.ndarray, triangles: np.ndarray,
                      region: np.ndarray | None = None, *, inner_shells: bool = True,
                      parts: HeadParts | None = None) -> tuple[Similarity, HeadFit | None]:
    """Any `align` value (alignment.resolve_alignment) → the transform; "auto" places the head with `place_head`."""
    if isinstance(align, (str, os.PathLike)) and os.fspath(align).lower() == "auto":
        fit = place_head(vertices, triangles, region, inner_shells=inner_shells, parts=parts)
        return fit.transform, fit
    return resolve_alignment(align, vertices, triangles)
