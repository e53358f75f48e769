"""The ``spreadlab`` command.

Commands so far: ``bench env`` (environment throughput beside mpe2 and VMAS). Training,
evaluation and reports arrive with their issues; each is a subcommand here.

Bad input ends with one line on stderr (``spreadlab: error: ...``) and exit status 2, never a
traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from typing import NoReturn

from spreadlab import __version__

EXIT_USAGE = 2
EXIT_FAILURE = 1


class UsageError(Exception):
    """Bad input from the command line: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and go through ``UsageError``."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return values


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _first_line(err: BaseException) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="spreadlab",
        description="Cooperative multi-agent RL on coverage (simple_spread): envs, training, "
        "evaluation and reports.",
    )
    parser.add_argument("--version", action="version", version=f"spreadlab {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    bench = commands.add_parser("bench", help="measure throughput (prints figures)")
    targets = bench.add_subparsers(dest="target", metavar="TARGET", parser_class=_Parser)
    targets.required = True
    env = targets.add_parser(
        "env",
        help="random-action joint steps/s: mpe2, our pettingzoo backend, SpreadEnv, VMAS",
        description="Random-action joint steps/s of mpe2's parallel_env, our pettingzoo "
        "backend, SpreadEnv (eager and compiled) and VMAS (when installed), in one run, "
        "with each figure's ratio to mpe2.",
    )
    env.add_argument("--agents", type=_int_list, default=[3, 10], help="agent counts (3,10)")
    env.add_argument(
        "--envs",
        type=_int_list,
        default=[1, 1024, 4096, 16384, 65536],
        help="batch sizes E for SpreadEnv and VMAS (1,1024,4096,16384,65536)",
    )
    env.add_argument(
        "--seconds", type=_positive_float, default=2.0, help="timing per figure, after warm-up (2)"
    )
    env.add_argument("--device", default="cpu", help="torch device for SpreadEnv/VMAS (cpu)")
    env.add_argument(
        "--compile",
        choices=["both", "on", "off"],
        default="both",
        help="SpreadEnv with torch.compile, without, or both (both)",
    )
    env.add_argument("--no-vmas", action="store_true", help="skip VMAS even if installed")
    env.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    env.set_defaults(handler=_bench_env)
    return parser


def _bench_env(args: argparse.Namespace) -> int:
    from spreadlab.bench import check_targets, format_table, run_env_throughput

    modes = {"both": (False, True), "on": (True,), "off": (False,)}[args.compile]
    start = time.perf_counter()

    def progress(message: str) -> None:
        print(f"[{time.perf_counter() - start:6.1f}s] {message}", file=sys.stderr, flush=True)

    rows = run_env_throughput(
        agent_counts=args.agents,
        env_counts=args.envs,
        seconds=args.seconds,
        compile_modes=modes,
        device=args.device,
        with_vmas=False if args.no_vmas else None,
        progress=progress,
    )
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=2))
        return 0
    print(format_table(rows))
    verdicts = check_targets(rows)
    if verdicts:
        print()
        print("\n".join(verdicts))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="spreadlab: %(levelname)s: %(message)s")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "device", None) is not None:
            from spreadlab.envs.spread import resolve_device

            resolve_device(args.device)
        return int(args.handler(args))
    except (UsageError, ValueError) as err:
        print(f"spreadlab: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print("spreadlab: error: out of memory (try fewer envs or agents)", file=sys.stderr)
        return EXIT_FAILURE
    except RuntimeError as err:  # torch reports allocation and device failures this way
        print(f"spreadlab: error: {_first_line(err)}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("spreadlab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
