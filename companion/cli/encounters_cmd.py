"""`selfprotect encounters DIR`: write seeded random collision courses as scenario files.

Then ``selfprotect sim --fast --suite DIR`` flies each one with and without self-protection and
counts what was avoided (by family, since the files are named FAMILY-NNN). The geometry is in
:mod:`sitl_mock.encounters`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections import Counter
from pathlib import Path

from companion.errors import ConfigError

HELP = "write random collision-course scenarios for `sim --suite`"

DEFAULT_COUNT = 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "Every encounter is one ball on a collision course with the vehicle (without protection "
        "the surfaces meet), at its altitude, inside the scan at t = 0. Families: head_on, "
        "crossing, overtaking, static, faster (a ball faster than the vehicle). The same "
        "arguments write the same files. Fly them: selfprotect sim --fast --suite DIR"
    )
    parser.add_argument("dir", type=Path, metavar="DIR", help="the folder to write (made if new)")
    parser.add_argument(
        "--count", type=int, default=DEFAULT_COUNT, help=f"how many encounters [{DEFAULT_COUNT}]"
    )
    parser.add_argument("--seed", type=int, default=1, help="the draws' seed [1]")
    parser.add_argument(
        "--families",
        default="all",
        metavar="LIST",
        help="comma-separated families, taken in turn [all]",
    )
    parser.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot", "both"),
        default="both",
        help="the mock autopilot's personality; both: in turn [both]",
    )
    parser.add_argument(
        "--mount",
        choices=("levelled", "body"),
        default="levelled",
        help="levelled: the scanner pitched up by the cruise pitch, its plane level while "
        "cruising; body: level in the body, as the shipped scenarios [levelled]",
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite files of the same names already there"
    )


def _families(text: str) -> tuple[str, ...]:
    from sitl_mock.encounters import FAMILIES

    if text.strip() == "all":
        return FAMILIES
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ConfigError(f"--families {text!r}: give family names, e.g. head_on,crossing")
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise ConfigError(
            f"--families: unknown {', '.join(map(repr, unknown))}; the families are "
            f"{', '.join(FAMILIES)} (or all)"
        )
    return names


def run(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise ConfigError(f"--count must be >= 1, got {args.count}")
    if args.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {args.seed}")
    families = _families(args.families)
    from sitl_mock.encounters import generate, scenario_toml

    autopilots = ("px4", "ardupilot") if args.autopilot == "both" else (args.autopilot,)
    encounters = generate(args.count, args.seed, families, autopilots, args.mount)
    folder: Path = args.dir
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{folder}: not a directory")
    paths = [folder / f"{e.name}.toml" for e in encounters]
    taken = [p for p in paths if p.exists()]
    if taken and not args.force:
        raise ConfigError(
            f"{taken[0]} exists ({len(taken)} of the {len(paths)} files do): give --force to "
            "overwrite them, or another DIR"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot make {folder}: {exc.strerror or exc}") from exc
    # (what makes these files again, from the values used, not the argv as typed)
    command = shlex.join(
        ["selfprotect", "encounters", str(folder), "--count", str(args.count), "--seed",
         str(args.seed), "--families", ",".join(families), "--autopilot", args.autopilot,
         "--mount", args.mount]
    )  # fmt: skip
    for enc, path in zip(encounters, paths, strict=True):
        try:
            path.write_text(scenario_toml(enc, command))
        except OSError as exc:
            raise ConfigError(f"cannot write {path}: {exc.strerror or exc}") from exc
    ours = set(paths)
    others = [p for p in folder.glob("*.toml") if p not in ours]
    per = Counter(e.family for e in encounters)
    print(
        f"wrote {len(paths)} encounters to {folder} ("
        + ", ".join(f"{per[f]} {f}" for f in families if per[f])
        + f"; seed {args.seed}, {args.mount} mount)"
    )
    if others:
        print(
            f"note: {folder} also holds {len(others)} other scenario file(s), which --suite "
            "flies too",
            file=sys.stderr,
        )
    print(f"fly them: selfprotect sim --fast --suite {shlex.quote(str(folder))}")
    return 0
