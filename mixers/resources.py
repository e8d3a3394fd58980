"""Named TOML documents: a file shipped in a package folder, or any file given by path.

Airframes (``mixers/airframes``) and scenarios (``sitl/scenarios``) are both looked up
this way, so a name and a path behave the same for every command that takes them.
"""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

__all__ = ["format_validation_error", "read_named_toml", "shipped_names"]


def _folder(package: str, folder: str) -> Any:
    """``package/folder``: a directory of the installed package (importlib.resources, whose
    import costs ``ftc run`` 10-30 ms of its start-up, only for a package that is not one)."""
    path = getattr(importlib.import_module(package), "__file__", None)
    if path is not None and (Path(path).parent / folder).is_dir():
        return Path(path).parent / folder
    from importlib import resources

    return resources.files(package) / folder


def shipped_names(package: str, folder: str) -> list[str]:
    """Names (file stems) of the ``*.toml`` files shipped in ``package/folder``."""
    base = _folder(package, folder)
    return sorted(p.name[: -len(".toml")] for p in base.iterdir() if p.name.endswith(".toml"))


def read_named_toml(name_or_path: str | Path, package: str, folder: str, kind: str,
                    error: type[Exception]) -> dict[str, Any]:
    """Decode a shipped ``kind`` by name, or a TOML file by path.

    A value counts as a path if it ends in ``.toml``, contains a ``/`` or names an
    existing file; otherwise it is a shipped name (a folder of the same name in the
    working directory, such as an earlier run's output, does not hide it).

    Raises
    ------
    error
        With a message naming the problem: unknown name (listing the shipped ones),
        missing file, or text that is not TOML.
    """
    text = str(name_or_path)
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file() or "/" in text:
        if not path.is_file():
            raise error(f"{kind} file {text!r} not found")
        raw = path.read_bytes()
    else:
        names = shipped_names(package, folder)
        if text not in names:
            raise error(f"unknown {kind} {text!r}; shipped {kind}s: {', '.join(names)} "
                        "(or give a path to a .toml file)")
        raw = (_folder(package, folder) / f"{text}.toml").read_bytes()
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise error(f"{kind} {text!r} is not valid TOML: {err}") from None


def format_validation_error(what: str, err: ValidationError) -> str:
    """A pydantic error as lines ``field.path: problem`` under ``invalid <what>:``.

    Unknown keys read "unknown key"; a model-level check that names its own field
    ("motors: motor number(s) [8] missing") is reported under that field.
    """
    lines = [f"invalid {what}:"]
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
            head, sep, rest = msg.partition(": ")
            if not e["loc"] and sep and head.isidentifier():
                loc, msg = head, rest
        lines.append(f"  {loc}: {msg}")
    return "\n".join(lines)
