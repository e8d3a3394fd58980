"""``ftc keygen FILE``: write a new MAVLink 2 signing key file (docs/link.md).

The file holds one random passphrase (192 bits, ``[A-Za-z0-9_-]``) on its first line,
mode 0600: the key convention of every ``--signing-key-file`` flag and of MAVProxy's
``signing key WORD``. An existing file is kept (exit 2) unless ``--force`` replaces it;
``--if-missing`` keeps it and succeeds, so a rig can run the command on every start
(the compose rig does).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "handler"]


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "keygen", help="write a new MAVLink 2 signing key file",
        description="Write a random passphrase to FILE (mode 0600) for --signing-key-file; "
        "give the same word to MAVProxy with `signing key WORD`.")
    parser.add_argument("file", type=Path, metavar="FILE", help="the key file to write")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--force", action="store_true", help="replace an existing file")
    group.add_argument("--if-missing", action="store_true",
                       help="keep an existing file (checked to be a valid key) and exit 0")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from ftc_link.errors import LinkConfigError
    from ftc_link.signing import load_key_file, write_key_file

    path: Path = args.file
    if path.exists() and not args.force:
        if not args.if_missing:
            print(f"ftc keygen: {path} exists; --force replaces it, --if-missing keeps it",
                  file=sys.stderr)
            return 2
        try:
            load_key_file(path)
        except LinkConfigError as err:
            print(f"ftc keygen: {err}", file=sys.stderr)
            return 2
        print(f"ftc keygen: keeping the key in {path}", file=sys.stderr)
        return 0
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_key_file(path)
    except OSError as err:
        print(f"ftc keygen: cannot write {path}: {err.strerror or err}", file=sys.stderr)
        return 2
    print(f"ftc keygen: wrote a new key to {path}", file=sys.stderr)
    return 0
