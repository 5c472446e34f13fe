"""The ``fusion-replay`` command line: a thin shell over library functions.

Sub-commands are imported only when invoked, so ``fusion-replay info`` never pays for torch,
rerun, scikit-learn or polars. Every error the tool raises on purpose is printed as one line and
exits with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import click

from replay import progress
from replay.errors import WARNING_PREFIX, FusionReplayError, one_line

__all__ = ["main"]

# name -> (module, attribute, one-line help). Modules are imported on first use.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "info": ("replay.commands", "info", "Summarise recordings: format, duration, topics."),
    "view": ("replay.commands", "view", "Log a raw recording to Rerun."),
    "run": ("replay.commands", "run", "Run a pipeline (TOML) over its recordings."),
    "echo": ("replay.everyday", "echo", "Print messages of a recording (text or JSON lines)."),
    "filter": ("replay.everyday", "filter_cmd",
               "Copy topics and a time range into a new recording (schemas kept)."),
    "reindex": ("replay.everyday", "reindex", "Rebuild the index of a damaged recording."),
    "export": ("replay.topic_table", "export",
               "Write one topic as a table (Parquet or CSV), one row per message."),
    "modules": ("replay.modules_cli", "modules",
                "List the registered modules: inputs, outputs, parameters."),
    "simulate": ("replay.simulate.cli", "simulate", "Generate recordings with the simulators."),
    "convert": ("replay.convert.cli", "convert",
                "Convert recordings (bag, mcap, ros2) and datasets (KITTI)."),
    "train": ("fusion.cli", "train", "Train a fusion network from recordings with ground truth."),
    "demo": ("metrics.demo", "demo", "The indoor fusion demo: four strategies, RMSE table."),
    "metrics": ("metrics.cli", "metrics", "Score predictions against ground truth."),
    "compare": ("metrics.experiment", "compare", "Run strategies side by side over recordings."),
    "report": ("metrics.report", "report", "Build tables and figures from saved results."),
    "localize": ("fusion.localization.cli", "localize",
                 "Fuse odometry and IMU with robot_localization's EKF/UKF (param files as-is)."),
    "calibrate": ("fusion.calibration.cli", "calibrate",
                  "Calibrate a rig's extrinsics from board detections (MCPE, FCPE, PSE)."),
}


class LazyGroup(click.Group):
    """A click group whose sub-commands live in modules imported on demand."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        spec = COMMANDS.get(cmd_name)
        if spec is None:
            return None
        module_name, attr, _help = spec
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name is not None and module_name.startswith(err.name):
                return _missing(cmd_name, _help)
            raise
        command = getattr(module, attr, None)
        return command if isinstance(command, click.Command) else _missing(cmd_name, _help)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, spec[2]) for name, spec in sorted(COMMANDS.items())]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _missing(name: str, help_text: str) -> click.Command:
    @click.command(name=name, help=help_text)
    def not_available() -> None:
        raise click.UsageError(f"'{name}' is not available in this build")

    return not_available


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.option("--msg-path", "msg_paths", multiple=True, metavar="DIR",
              type=click.Path(path_type=Path, file_okay=False),
              help="A folder of .msg/.idl definitions for message types a recording does not "
              "embed (ROS2 .db3 bags, custom types); repeatable, before the command.")
@click.version_option(package_name="fusion-replay")
@click.pass_context
def cli(ctx: click.Context, debug: bool, msg_paths: tuple[Path, ...]) -> None:
    """Replay recorded field runs through multi-sensor fusion strategies."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    if msg_paths:
        from replay.sources.msg_path import set_msg_paths

        set_msg_paths(msg_paths)


def _click_error(err: click.ClickException, args: list[str]) -> str:
    """click's usage error as one line (its own text is a usage block of three lines)."""
    text = one_line(err.format_message())
    files = [a for a in args if a.startswith("-") and len(a) > 1 and os.path.exists(a)]
    if isinstance(err, click.NoSuchOption) and files:
        name = files[0]
        text += f" (to name the file {name}, write ./{name} or put it after --)"
    ctx = getattr(err, "ctx", None)
    if isinstance(err, click.UsageError) and ctx is not None:
        text += f" (see '{ctx.command_path} --help')"
    return text


def _show_warning(
    message: Warning | str, category: type[Warning], filename: str, lineno: int,
    file: Any = None, line: str | None = None,
) -> None:
    click.echo(f"{WARNING_PREFIX}{one_line(str(message))}", err=True)


def _msg_paths_first(args: list[str]) -> list[str]:
    """``--msg-path DIR`` anywhere on the line moved before the command (a group option)."""
    front: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            rest.extend(args[i:])
            break
        if a == "--msg-path" and i + 1 < len(args):
            front.extend(args[i:i + 2])
            i += 2
            continue
        if a.startswith("--msg-path="):
            front.append(a)
        else:
            rest.append(a)
        i += 1
    return [*front, *rest]


GLOBAL_FLAGS = ("--debug",)
"""The group's flags, accepted after the sub-command too (``fusion-replay info --debug X``)."""


def hoist_global_flags(args: list[str]) -> list[str]:
    """``args`` with every global flag (before a bare ``--``) moved in front of the
    sub-command, where click expects it."""
    end = args.index("--") if "--" in args else len(args)
    flags = [a for a in args[:end] if a in GLOBAL_FLAGS]
    rest = [a for a in args[:end] if a not in GLOBAL_FLAGS]
    return [*dict.fromkeys(flags), *rest, *args[end:]]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = hoist_global_flags(_msg_paths_first(sys.argv[1:] if argv is None else list(argv)))
    debug = "--debug" in args[: args.index("--") if "--" in args else len(args)]
    progress.enable()
    previous = warnings.showwarning
    if not debug:
        warnings.showwarning = _show_warning
    try:
        result: Any = cli.main(args=args, prog_name="fusion-replay", standalone_mode=False)
    except FusionReplayError as err:
        if debug:
            raise
        click.echo(f"fusion-replay: error: {one_line(str(err))}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("fusion-replay: aborted", err=True)
        return 130
    except click.ClickException as err:
        click.echo(f"fusion-replay: error: {_click_error(err, args)}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("fusion-replay: interrupted", err=True)
        return 130
    except BrokenPipeError:
        return 0
    finally:
        warnings.showwarning = previous
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
