"""The ``reproduce`` subcommand: a thesis study with simulated participants, held against the thesis."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "reproduce",
        help="run a thesis protocol with simulated participants and hold its findings against the thesis",
        description=(
            "For each PROTOCOL: run the whole study headless with simulated participants (at the protocol's "
            "planned N unless --participants says otherwise), export it, analyse the export with the thesis's "
            "conventions, and evaluate the thesis's findings for the protocol (analysis/thesis_findings.yaml) "
            "against the simulated comparisons. Writes OUT/<protocol>/ (study.db, run.json, export/, analysis/, "
            "findings.json) and, with --report, a Markdown report of every protocol side by side with the thesis."
        ),
    )
    p.add_argument("protocols", nargs="+", type=Path, metavar="PROTOCOL", help="protocol YAML file(s)")
    p.add_argument("--out", required=True, type=Path, help="output directory; each protocol gets OUT/<name>/")
    p.add_argument("--participants", nargs="+", default=None, metavar="N|NAME=N",
                   help="simulated participants: one N for every protocol, or NAME=N per protocol (the file's stem); "
                        "default: each protocol's planned N, as the thesis ran it")
    p.add_argument("--seed", type=int, default=0, help="study seed (allocation, scenes, participants; default 0)")
    p.add_argument("--reuse", action="store_true",
                   help="keep a finished pilot whose run.json matches (protocol contents, N, seed); redo export and analysis")
    p.add_argument("--report", type=Path, default=None, metavar="FILE", help="write the side-by-side Markdown report here")
    p.add_argument("--checkpoint-dir", default=None, help="where relative checkpoint paths resolve (default: the shipped maps)")
    p.add_argument("--json", action="store_true", help="print each run and its findings as JSON")
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from server.core.config import get_settings
    from server.pilot.reproduce import reproduce

    settings = get_settings(checkpoint_dir=args.checkpoint_dir)
    counts = _participants(args.participants, [p.stem for p in args.protocols])
    log = None if args.json else (lambda line: print(line, file=sys.stderr))
    runs = []
    for protocol in args.protocols:
        name = protocol.stem
        run = reproduce(protocol, out=args.out / name, checkpoint_dir=settings.checkpoint_dir,
                        participants=counts.get(name), seed=args.seed, reuse=args.reuse, log=log)
        runs.append(run)
        agree = sum(f["agree"] is True for f in run.findings)
        if not args.json:
            print(f"{run.protocol}: {run.participants} participants, {run.trials} trials, pilot {run.pilot_wall_s:.0f} s; "
                  f"{agree} of {len(run.findings)} findings agree")
    if args.report is not None:
        from analysis.reproduction import write_report

        given = sys.argv[2:] if sys.argv[1:2] == ["reproduce"] else []
        write_report(runs, args.report, command=" ".join(["teleop-study", "reproduce", *given]))
        if not args.json:
            print(f"report: {args.report}")
    if args.json:
        print(json.dumps([{**r.to_json(), "findings": r.findings} for r in runs], indent=2, ensure_ascii=False))
    return 0


def _participants(values: list[str] | None, names: list[str]) -> dict[str, int]:
    """``--participants``: one N for every protocol, or NAME=N per protocol."""
    from server.kernel.errors import ConfigError

    if not values:
        return {}
    if len(values) == 1 and "=" not in values[0]:
        try:
            return dict.fromkeys(names, int(values[0]))
        except ValueError:
            raise ConfigError(f"--participants takes a number or NAME=N, got {values[0]!r}") from None
    counts: dict[str, int] = {}
    for value in values:
        name, _, number = value.partition("=")
        if name not in names or not number.isdigit():
            raise ConfigError(f"--participants {value!r}: expected NAME=N with NAME one of {', '.join(names)}")
        counts[name] = int(number)
    return counts
