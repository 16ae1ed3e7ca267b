"""Pairs from target images and a robot log: ``POST /api/detect`` (what ``eyetohand
calibrate --images DIR --robot LOG`` does)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated, Any, Optional

from fastapi import APIRouter, File, Form, UploadFile

from ...core.errors import EyetohandError, InputError
from ...core.io import jsonable
from ..schemas import ERRORS, DetectOut, Problem, safe_file_name

#: images in one POST /api/detect
MAX_IMAGES = 1000

router = APIRouter(tags=["pairs"])


@router.post("/api/detect", response_model=DetectOut, responses={**ERRORS, 501: {"model": Problem}})
def detect_pairs(images: Annotated[list[UploadFile], File(description="target images")],
                 robot: Annotated[UploadFile, File(description="robot log CSV (columns image,x,y,z)")],
                 units: Annotated[Optional[str], Form(description="robot unit (default mm)")] = None
                 ) -> dict[str, Any]:
    """Detect the target in each image and pair the detections with the robot log."""
    if len(images) > MAX_IMAGES:
        raise InputError(f"images: {len(images)} files; send at most {MAX_IMAGES} at once")
    return jsonable(pairs_from_uploads(images, robot, units), nonfinite_as_null=True)


def pairs_from_uploads(images: list[UploadFile], robot: UploadFile, units: str | None) -> dict[str, Any]:
    """Save the uploads in a temporary folder and hand them to the library's image workflow
    (:func:`eyetohand.imaging.pairing.pairs_from_images`).  Returns the pairs with the pairing
    report and every detection."""
    from ...imaging.pairing import pairs_from_images     # lazy: OpenCV and scipy, for this route only

    with tempfile.TemporaryDirectory(prefix="eyetohand-detect-") as tmp:
        folder = Path(tmp) / "images"
        folder.mkdir()
        for i, f in enumerate(images):
            name = safe_file_name(f.filename)
            if not name:
                raise InputError(f"images[{i}]: the upload has no file name")
            if (folder / name).exists():
                raise InputError(f"images[{i}]: {name!r} is uploaded twice")
            (folder / name).write_bytes(f.file.read())
        log = Path(tmp) / (safe_file_name(robot.filename) or "robot.csv")
        log.write_bytes(robot.file.read())
        try:
            pairs, report, results = pairs_from_images([folder], log, units=units or "mm")
        except EyetohandError as exc:  # name files by the uploaded names, not the temporary folder
            raise type(exc)(str(exc).replace(str(folder) + "/", "").replace(str(Path(tmp)) + "/", "")) from None
    detections = [{"image": p.name, "status": d.status, "u": d.u if d.ok else None, "v": d.v if d.ok else None,
                   "radius": d.radius if d.ok else None, "message": d.message} for p, d in results]
    return {"source": f"{len(images)} images and {log.name}", "units": pairs.units, "pairs": pairs.to_records(),
            "report": report.to_dict(), "detections": detections}
