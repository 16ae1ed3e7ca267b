"""How the service answers an error: ``{"detail": message}`` with the status of its kind.

A request that fails validation gets one sentence naming the field
(:func:`validation_message`); a library error its own message: an
:class:`~eyetohand.core.errors.EyetohandError` 422, an unknown id or cell 404, a
registry conflict or a cell with no active calibration 409, a full queue 429, a
full disk 507, a database or folder that cannot be used 503; anything else (a
bug) 500, its traceback in the server's log.
"""

from __future__ import annotations

import errno
from typing import Any, Callable

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError, OperationalError, SQLAlchemyError

from ..core.errors import EyetohandError
from ..registry import Conflict, NoActiveCalibration, UnknownCalibration, UnknownCell
from .jobs import TooManyJobs
from .schemas import REFUSAL
from .state import NotFound

#: error class -> status; the answer is the error's message
STATUS: dict[type[Exception], int] = {
    EyetohandError: 422, UnknownCalibration: 404, UnknownCell: 404, NotFound: 404, Conflict: 409,
    NoActiveCalibration: 409, TooManyJobs: 429,
}


def _loc(loc: tuple[Any, ...]) -> str:
    """``("body", "pairs", 3, "x")`` -> ``pairs[3].x``."""
    out = ""
    for part in loc[1:] if loc and loc[0] in ("body", "query", "path") else loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _one_message(e: dict[str, Any]) -> tuple[int, str]:
    """(status, sentence) of one pydantic error."""
    where, typ, ctx = _loc(tuple(e.get("loc", ()))), e.get("type", ""), e.get("ctx") or {}
    if typ == "json_invalid":
        at = e["loc"][-1] if e.get("loc") else None
        where_txt = f", at character {at}" if isinstance(at, int) else ""
        return 400, f"malformed JSON in the request body ({ctx.get('error', e.get('msg'))}{where_txt})"
    if typ == REFUSAL:
        return 422, str(e.get("msg"))
    if typ == "missing":
        return 422, ("the request body is missing; send JSON (Content-Type: application/json)" if not where
                     else f"{where}: missing field")
    if typ == "finite_number":
        return 422, f"{where} is {e.get('input')!r}; every value must be a finite number"
    if typ in ("float_type", "float_parsing", "int_type", "int_parsing", "int_from_float"):
        return 422, f"{where} is not a number ({e.get('input')!r})"
    if typ == "extra_forbidden":
        return 422, f"{where}: unknown field"
    if typ in ("model_attributes_type", "dict_type", "model_type") and not where:
        return 422, ("the request body must be JSON (Content-Type: application/json)"
                     if isinstance(e.get("input"), (bytes, str)) else "the request body must be a JSON object")
    if typ == "too_short":
        return 422, f"{where} is empty; give at least {ctx.get('min_length', 1)}"
    if typ in ("greater_than_equal", "less_than"):
        bound = (e.get("msg") or "").replace("Input should be ", "")
        return 422, f"{where} must be an integer {bound}; got {e.get('input')!r}"
    if typ == "too_long":
        return 422, f"{where} has too many entries (at most {ctx.get('max_length')})"
    if typ == "literal_error":
        return 422, f"{where} must be one of {ctx.get('expected')}; got {e.get('input')!r}"
    return 422, f"{where}: {e.get('msg')}" if where else str(e.get("msg"))


def validation_message(exc: RequestValidationError) -> tuple[int, str]:
    """(status, one sentence) for a request that failed validation: the first problem, naming
    its field, and how many more there are."""
    errs = exc.errors()
    if not errs:
        return 422, "invalid request"
    status, msg = _one_message(errs[0])
    more = len(errs) - 1
    if status == 400 or not more:
        return status, msg
    return status, msg + f" (and {more} more problem{'s' if more > 1 else ''})"


def _answer(status: int) -> Callable[[Request, Exception], Any]:
    async def handler(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status)
    return handler


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    status, msg = validation_message(exc)
    return JSONResponse({"detail": msg}, status_code=status)


async def _database(request: Request, exc: SQLAlchemyError) -> JSONResponse:
    msg = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
    if isinstance(exc, OperationalError) and "full" in msg.lower():
        return JSONResponse({"detail": f"the registry database is full ({msg}); free some space"}, status_code=507)
    if isinstance(exc, IntegrityError):
        return JSONResponse({"detail": f"the change conflicts with the registry ({msg})"}, status_code=409)
    return JSONResponse({"detail": f"the registry database cannot be used ({msg})"}, status_code=503)


async def _storage(request: Request, exc: OSError) -> JSONResponse:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return JSONResponse({"detail": f"the data folder is full ({exc.strerror}); free some space"}, status_code=507)
    return JSONResponse({"detail": f"the data folder cannot be used ({exc.strerror or exc})"}, status_code=503)


async def _bug(request: Request, exc: Exception) -> JSONResponse:
    # a bug: still a JSON answer (the traceback goes to the server's log)
    return JSONResponse({"detail": f"internal error ({type(exc).__name__})"}, status_code=500)


def install(app: FastAPI) -> None:
    """Register the service's error answers on ``app``."""
    app.add_exception_handler(RequestValidationError, _invalid)
    for error, status in STATUS.items():
        app.add_exception_handler(error, _answer(status))
    app.add_exception_handler(SQLAlchemyError, _database)
    app.add_exception_handler(OSError, _storage)
    app.add_exception_handler(Exception, _bug)
