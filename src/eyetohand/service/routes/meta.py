"""What the service offers: its health, the library's registries (models, optimizers), the
page's features and the bundled data set."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ...data.datasets import paper
from ...exchange.export import FORMATS
from ...fitting.outliers import OUTLIER_MODES
from ...fitting.choice import model_menu
from ...optimize import OPTIMIZERS
from ...version import __version__
from ..lengths import length_format
from ..schemas import PairsOut
from ..state import State
from ..views import library_defaults

router = APIRouter()


@router.get("/api/health", tags=["service"])
def health(state: State) -> dict[str, Any]:
    """Liveness: version and number of stored calibrations."""
    return {"status": "ok", "version": __version__, "calibrations": len(state.registry)}


@router.get("/api/models", tags=["registries"])
async def models() -> list[dict[str, Any]]:
    """The model registry (for the model menu): kind, summary, whether it maps at several heights;
    then the residual-corrected kinds ``<base>+rbf`` (``corrected``: true) of the single-height ones,
    and ``auto`` (:func:`eyetohand.fitting.choice.model_menu`)."""
    return model_menu()


@router.get("/api/optimizers", tags=["registries"])
async def optimizers() -> list[dict[str, Any]]:
    """The optimizer registry (for the optimizer menu): name, summary and presets where defined."""
    return [{"name": name, "summary": spec.summary, "presets": sorted(spec.presets) if len(spec.presets) > 1 else []}
            for name, spec in OPTIMIZERS.items()]


@router.get("/api/features", tags=["registries"])
async def features() -> dict[str, Any]:
    """What the page offers: the library's defaults, the outlier modes, automatic model choice,
    detection and the paper comparison; and how it prints lengths (`length_format`, the rule of
    eyetohand.core.formatting: eyetohand.service.lengths)."""
    return {"defaults": library_defaults(), "auto": True, "outliers": list(OUTLIER_MODES),
            "detect": True, "paper_compare": True,
            "export_formats": [{"name": k, "summary": summary} for k, (summary, _) in FORMATS.items()],
            "length_format": length_format()}


@router.get("/api/datasets/paper", tags=["pairs"], response_model=PairsOut)
def paper_dataset() -> dict[str, Any]:
    """The paper's Table 1 (16 calibration pairs), bundled with the package."""
    d = paper()
    return {"source": "paper Table 1", "units": d.calibration.units, "pairs": d.calibration.to_records()}
