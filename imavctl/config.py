"""Strict configuration models and TOML loading shared by arena, profiles and sim settings.

Unknown keys and NaN/inf are rejected; validation errors name the dotted key path.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError

from imavctl.errors import ConfigError, SourceLocation
from imavctl.inputs import byte_position, read_input_file


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number (NaN and inf are not allowed)")
    return value


FiniteFloat = Annotated[float, AfterValidator(_finite)]


class StrictModel(BaseModel):
    """Base for every config model: immutable, unknown keys rejected, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


M = TypeVar("M", bound=BaseModel)


def _key_path(loc: tuple[Any, ...], data: Any) -> str:
    """Dotted path like ``poles[3].radius_m``, using names for list items when they have one."""
    parts: list[str] = []
    node = data
    for item in loc:
        if isinstance(item, int):
            label = f"[{item}]"
            if isinstance(node, list) and 0 <= item < len(node) and isinstance(node[item], dict):
                name = node[item].get("name", node[item].get("id"))
                if name is not None:
                    label = f"[{item}] ({name})"
            parts.append(label)
            node = node[item] if isinstance(node, list) and 0 <= item < len(node) else None
        else:
            parts.append(("." if parts else "") + str(item))
            node = node.get(item) if isinstance(node, dict) else None
    return "".join(parts) or "<root>"


def validation_to_config_error(exc: ValidationError, file: str, data: Any) -> ConfigError:
    """Turn a pydantic error into one ConfigError listing every bad key with its reason.

    Parameters
    ----------
    exc : pydantic.ValidationError
        The validation failure.
    file : str
        The file the data came from (for the error's location).
    data : Any
        The parsed data, used to spell key paths (``walls[2].from_m``) with list indices.

    Returns
    -------
    ConfigError
        Located at the first bad key; the message lists every other one ("also ...").
    """
    lines = []
    for err in exc.errors():
        path = _key_path(tuple(err["loc"]), data)
        reason = err["msg"]
        if err["type"] == "extra_forbidden":
            reason = "unknown key (check its spelling; see the documented keys)"
        elif err["type"] == "missing":
            reason = "required key is missing"
        lines.append(f"{path}: {reason}")
    first = lines[0]
    where = SourceLocation(file=file, key=first.split(":", 1)[0])
    message = first.split(":", 1)[1].strip()
    if len(lines) > 1:
        message += "\n" + "\n".join(f"  also {line}" for line in lines[1:])
    return ConfigError(message, where)


def read_toml(path: Path, what: str = "file") -> dict[str, Any]:
    """Read a TOML file safely (regular files only, bounded size, UTF-8).

    Parameters
    ----------
    path : Path
        The file to read.
    what : str
        What the file is, for messages ("arena file", "controller profile", ...).

    Returns
    -------
    dict
        The parsed TOML table.

    Raises
    ------
    ConfigError
        Not readable, not UTF-8 (located at the byte), or not valid TOML (line and column).
    """
    data = read_input_file(path, what)  # regular files only, bounded: never hangs on a FIFO
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")  # the BOM some Windows editors write
    except UnicodeDecodeError as exc:
        line, col = byte_position(data, exc.start)
        raise ConfigError(
            f"byte 0x{data[exc.start]:02x} is not UTF-8 text: this does not look like a TOML {what}",
            SourceLocation(str(path), line, col),
            hint="save the file as plain UTF-8 text",
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        found = re.search(r"\s*\(at line (\d+), column (\d+)\)", msg)
        lineno = colno = None
        if found:  # Python 3.11's tomllib only gives the position inside the message
            lineno, colno = int(found.group(1)), int(found.group(2))
            msg = msg[: found.start()] + msg[found.end() :]
        raise ConfigError(
            f"invalid TOML: {msg}", SourceLocation(str(path), lineno, colno)
        ) from None


def load_model(model: type[M], path: Path, what: str = "file") -> M:
    """Load and validate a TOML file into ``model``.

    Parameters
    ----------
    model : type of StrictModel
        The pydantic model (unknown keys are rejected, NaN and infinities too).
    path : Path
        The TOML file.
    what : str
        What the file is, for messages.

    Returns
    -------
    StrictModel
        The validated model.

    Raises
    ------
    ConfigError
        Unreadable or invalid file, or invalid values; the error names the key path.
    """
    data = read_toml(path, what)
    return parse_model(model, data, str(path))


def parse_model(model: type[M], data: dict[str, Any], file: str) -> M:
    """Validate already parsed data into ``model``; a failure is a ConfigError naming ``file``
    and the key path (see ``validation_to_config_error``)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise validation_to_config_error(exc, file, data) from None


def merge_dicts(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``override``'s keys set, nested dicts merged key by key (neither is changed)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_dicts(out[key], value)
        else:
            out[key] = value
    return out
