"""The `pglab` command: wiring only.

Commands form a two-level tree (`pglab theory run`, `pglab demo`). Each leaf is a frozen
dataclass parsed by tyro, whose field docstrings are its `--help`; the handler receives the
parsed config. Library errors (`ValueError`) become a one-paragraph message and exit code 2.
"""

from __future__ import annotations

import dataclasses
import errno
import re
import sys
from dataclasses import dataclass
from typing import Annotated, Callable

from rich.console import Console

from pglab.runtime import configure_cpu


@dataclass(frozen=True)
class Command:
    summary: str
    config: Callable[[], type]  # lazy: importing JAX for `pglab --help` would be slow
    handler: Callable[[], Callable]


def _lazy(module: str, config: str, handler: str
          ) -> tuple[Callable[[], type], Callable[[], Callable]]:
    """A command's config class and handler, ``module.config`` and ``module.handler``,
    imported only when the command runs (or prints its --help)."""
    def load(name: str) -> Any:
        from importlib import import_module
        return getattr(import_module(module), name)

    return (lambda: load(config)), (lambda: load(handler))


def _theory(name: str) -> tuple[Callable[[], type], Callable[[], Callable]]:
    def config():
        from pglab.theory import commands
        return commands.CONFIGS[name]

    def handler():
        from pglab.theory import commands
        return commands.HANDLERS[name]

    return config, handler


TREE: dict[str, dict[str, Command] | Command] = {
    "train": Command("Train a deep agent (see --algo in its --help) on a gymnasium env, one "
                     "or several seeds.", *_lazy("pglab.training.commands", "Train", "train")),
    "sweep": Command("Run a sweep spec (configurations × envs × grids × seeds) on a backend.",
                     *_lazy("pglab.runner.commands", "Sweep", "sweep")),
    "tune": Command("Search a configuration's hyperparameters with Optuna (pglab[tune]): "
                    "trials as run directories, pruning, resumable.",
                    *_lazy("pglab.tune.commands", "Tune", "tune")),
    "report": Command("Report of a sweep directory: curves, tables, sensitivity, IQM "
                      "intervals (report.md and report.html).", *_lazy("pglab.results.commands", "Report", "report")),
    "eval": Command("Evaluate a run directory's newest checkpoint (optionally record a video).",
                    *_lazy("pglab.training.commands", "Eval", "evaluate_run")),
    "export": Command("Write a run directory's policy as a portable file: npz (numpy only), "
                      "jax.export or ONNX.", *_lazy("pglab.export", "Export", "export")),
    "theory": {
        "run": Command("Run one tabular method on a finite MDP (exact or sampled gradients).",
                       *_theory("run")),
        "compare": Command("All exact methods on one MDP: gap vs iteration with bounds, "
                           "iterations to ε.", *_theory("compare")),
        "hard": Command("Li et al.'s hard instance: softmax PG takes exponential time, NPG "
                        "does not.", *_theory("hard")),
        "lqr": Command("Scalar LQR: vanilla vs natural gradient paths in (k, σ).",
                       *_theory("lqr")),
        "two-state": Command("Two-state stay/switch problem: softmax PG vs NPG.",
                             *_theory("two-state")),
    },
    "demo": Command("A tour in about four minutes: the theory lab's exact methods vs their "
                    "bounds and the hard instance, natural gradients on the LQR, TD3 vs "
                    "TD3-ALD and PPO vs TRPO; plots and report.md under demo-output/.",
                    *_lazy("pglab.demo", "Demo", "main")),
}

GROUP_SUMMARIES = {"theory": "The exact theory lab on finite MDPs, the LQR and the hard "
                             "instance."}


# Each option's default shows once in --help. tyro appends "(default: X)" to every
# docstring: for an option whose None or () means "not given" that reads "(default: None)"
# or "(default: )", and where the docstring already names the real default ("(default
# 10)", "Default: 16 on local") it says it twice. So a docstring that names its default or
# says when the option is required gets no hint, another option left unset by default gets
# "(optional)", and the rest keep tyro's. `tyro.conf.DisallowNone` drops the "{None}|" that
# tyro offers for `X | None` options: leaving the option out is what None means.
_STATES_DEFAULT = re.compile(r"\b(default|required)\b", re.IGNORECASE)


def _reflow(text: str) -> str:
    """A docstring as one paragraph per blank-line-separated block: tyro keeps the line
    breaks of indented continuation lines, which then break mid-sentence in --help."""
    return "\n\n".join(" ".join(block.split()) for block in re.split(r"\n\s*\n", text))


def _one_default(field):
    """A field spec of tyro's with its helptext reflowed and its default hint as above."""
    import tyro

    text = field.helptext() if callable(field.helptext) else field.helptext
    text = None if text is None else _reflow(text)
    unset = field.default is None or (isinstance(field.default, tuple) and not field.default)
    hint = "" if text and _STATES_DEFAULT.search(text) else "(optional)" if unset else None
    typ = field.type if hint is None else Annotated[
        field.type, tyro.conf.arg(help_behavior_hint=hint)]
    return dataclasses.replace(field, type=typ, helptext=text)


def help_registry():
    """tyro's rules, with every dataclass command's options passed through `_one_default`."""
    from tyro.constructors import ConstructorRegistry, StructConstructorSpec

    registry = ConstructorRegistry()
    inside: list[type] = []  # the rule asks tyro's own dataclass rule, which must not re-enter it

    @registry.struct_rule
    def one_default_per_option(info):
        if inside or not dataclasses.is_dataclass(info.type):
            return None
        inside.append(info.type)
        try:
            spec = ConstructorRegistry.get_struct_spec(info)
        finally:
            inside.pop()
        if not isinstance(spec, StructConstructorSpec):
            return spec
        return dataclasses.replace(spec, fields=tuple(_one_default(f) for f in spec.fields))

    return registry


def _print_listing(prog: str, entries: dict, summaries: dict) -> None:
    lines = [f"usage: {prog} COMMAND [OPTIONS]", ""]
    if prog == "pglab":
        lines += ["pglab — policy-gradient reinforcement learning, from exact theory to deep "
                  "continuous control.", ""]
    lines.append("commands:")
    width = max(len(k) for k in entries) + 2
    for name, entry in entries.items():
        text = entry.summary if isinstance(entry, Command) else summaries.get(name, "")
        lines.append(f"  {name:<{width}}{text}")
    lines += ["", f"Run '{prog} COMMAND --help' for the options of a command."]
    print("\n".join(lines))


def dispatch(argv: list[str]) -> int:
    err = Console(stderr=True)
    node: dict | Command = TREE
    prog = "pglab"
    # --debug anywhere: let errors raise with their traceback.
    debug = "--debug" in argv
    rest = [a for a in argv if a != "--debug"]
    while isinstance(node, dict):
        if not rest or rest[0] in ("-h", "--help"):
            _print_listing(prog, node, GROUP_SUMMARIES)
            return 0 if rest else 2
        name = rest.pop(0)
        if name == "--version":
            from pglab import __version__
            print(f"pglab {__version__}")
            return 0
        if name not in node:
            err.print(f"{prog}: unknown command {name!r}; choose one of "
                      f"{', '.join(node)} (see '{prog} --help')", highlight=False)
            return 2
        node = node[name]
        prog = f"{prog} {name}"
    import tyro

    cfg = tyro.cli(node.config(), args=rest, prog=prog, description=node.summary,
                   config=(tyro.conf.DisallowNone,), registry=help_registry())
    try:
        result = node.handler()(cfg)
    except ValueError as e:
        if debug:
            raise
        err.print(f"{prog}: error: {e}", highlight=False, markup=False, soft_wrap=True)
        err.print("(run with --debug for the traceback)", highlight=False, style="dim")
        return 2
    except OSError as e:
        if debug:
            raise
        where = f" writing {e.filename}" if e.filename else ""
        hint = ""
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            hint = ("; every file is written atomically, so finished runs and the last "
                    "checkpoints are intact: free some space and rerun the same command to "
                    "resume")
        err.print(f"{prog}: error{where}: {e.strerror or e}{hint}", highlight=False,
                  markup=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        err.print(f"{prog}: interrupted; rerun the same command to resume", highlight=False)
        return 130
    return int(result or 0)


def main(argv: list[str] | None = None) -> int:
    # Before any command imports JAX: its CPU client reads these settings when it starts.
    configure_cpu()
    return dispatch(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())
