"""Pair files parsed by the library's loader: ``POST /api/pairs/parse``."""

from __future__ import annotations

import csv
import tempfile
from pathlib import Path
from typing import Any

from fastapi import APIRouter

from ...calibration.calibrate import MAX_PAIRS
from ...core.errors import EyetohandError, InputError
from ...data.pairs import load_pairs
from ..schemas import ERRORS, PairsOut, ParseRequest

router = APIRouter(tags=["pairs"])


@router.post("/api/pairs/parse", response_model=PairsOut, responses=ERRORS)
def parse_pairs(req: ParseRequest) -> dict[str, Any]:
    """Parse a pair file (CSV or JSON text) with the library's loader; errors name the line and column."""
    with tempfile.TemporaryDirectory(prefix="eyetohand-parse-") as tmp:
        path = Path(tmp) / req.name
        path.write_bytes(req.text.encode("utf-8"))
        try:
            pairs = load_pairs(path, units=req.units)
        except EyetohandError:
            raise
        except RecursionError:
            raise InputError(f"{req.name}: the JSON is nested too deeply to be a pair file") from None
        except (csv.Error, ValueError, TypeError, UnicodeError) as exc:
            raise InputError(f"{req.name}: cannot be read as pairs ({exc})") from None
    if len(pairs) > MAX_PAIRS:
        raise InputError(f"{req.name}: {len(pairs)} pairs; a calibration takes at most {MAX_PAIRS}")
    return {"source": req.name, "units": pairs.units, "pairs": pairs.to_records()}
