"""The ``nmpc-vpc`` command line.

``nmpc-vpc --help`` lists the commands; each has ``--help`` with examples. User mistakes
(unknown solver, scenario, formulation, bad horizon or duration, a wrong suite file, a
broken QP file, an output path that cannot be written, a bad --scheduler, ...) print one
line naming the option, file or key and what is legal, and exit with status 2, without a
traceback. Arguments are checked before anything expensive runs. Each command that writes
files owns its output folder's previous outputs (:mod:`nmpc_vpc.outputs`).
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import tempfile
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .cliargs import HelpFormatter, Parser, check_names, positive, unrecognized
from .errors import NmpcVpcError, UsageError  # UsageError stays importable from here
from .notices import LOGGER, notices_shown
from .outputs import MANIFEST, OutputFolder

DEFAULTS: dict[str, Any] = {
    "scenarios": "paper-circle,paper-figure8", "formulations": "ltv", "horizons": "3,20",
    "control_horizon": 2, "tol": 1e-6, "repeat": 1, "seed": 0, "warm": True, "batch": 1,
}
#: The longest run the CLI accepts, in control steps (its arrays take ~300 bytes a step).
MAX_STEPS = 10**7
#: Seconds to wait for a --scheduler to answer.
SCHEDULER_TIMEOUT = 5.0
#: The output folders of the running command (their records are written at its end).
_WRITING: list[OutputFolder] = []


# ---------------------------------------------------------------------------- validation
def _split(text: str | None) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def _names(cfg: dict[str, Any], key: str, where: dict[str, str]) -> list[str]:
    """The comma-separated names of ``cfg[key]``; an empty list is a mistake."""
    names = _split(cfg[key])
    if not names:
        raise UsageError(f"{where.get(key, '--' + key)} {cfg[key]!r} names no "
                         f"{key[:-1]}; give comma-separated names, e.g. --{key} "
                         f"{DEFAULTS.get(key, 'daqp,osqp')}")
    return names


def _check_horizons(text: str, control: int | None) -> list[int]:
    try:
        values = [int(t) for t in _split(text)]
    except ValueError:
        raise UsageError(f"bad horizon list {text!r}; give positive integers, e.g. 3,10,20"
                         ) from None
    if not values or any(v < 1 for v in values):
        raise UsageError(f"bad horizon list {text!r}; give positive integers, e.g. 3,10,20")
    if control is not None and (control < 1 or control > min(values)):
        raise UsageError(f"bad control horizon {control}; it must be in [1, {min(values)}] "
                         "(at most the smallest horizon)")
    return values


def _check_duration(duration: float | None, scenarios: Sequence[Any], what: str) -> None:
    """A duration of at least one control step, and at most MAX_STEPS, of each scenario."""
    if duration is None:
        return
    for sc in scenarios:
        steps = round(duration / sc.dt)
        if steps < 1:
            raise UsageError(f"{what} {duration:g} s is shorter than one control step of "
                             f"{sc.name} (dt = {sc.dt:g} s); give at least {sc.dt:g}")
        if steps > MAX_STEPS:
            raise UsageError(f"{what} {duration:g} s is {steps:.3g} control steps of {sc.name} "
                             f"(dt = {sc.dt:g} s); at most {MAX_STEPS:.0e} steps, i.e. "
                             f"{MAX_STEPS * sc.dt:g} s")


def check_scheduler(address: str) -> str:
    """A Dask scheduler address of the form ``[tcp|tls]://HOST:PORT``, reachable now.

    Checked before anything runs: the form, that dask.distributed is installed, a TCP
    connection within SCHEDULER_TIMEOUT seconds and, over TCP, the first byte of the
    handshake a Dask scheduler sends on accepting (Dask itself waits for it forever).
    """
    import importlib.util
    import socket

    form = (f"bad --scheduler address {address!r}; give tcp://HOST:PORT, e.g. "
            "tcp://127.0.0.1:8786")
    scheme, sep, rest = address.strip().partition("://")
    if not sep:
        scheme, rest = "tcp", address.strip()
    host, colon, port = rest.rpartition(":")
    if (scheme not in ("tcp", "tls") or not colon or not host or not port.isdigit()
            or not 0 < int(port) < 65536 or "/" in host):
        raise UsageError(form)
    if importlib.util.find_spec("distributed") is None:
        raise UsageError("--scheduler needs dask.distributed: pip install 'nmpc-vpc[cluster]'")
    address = f"{scheme}://{host}:{port}"
    try:
        sock = socket.create_connection((host.strip("[]"), int(port)), SCHEDULER_TIMEOUT)
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise UsageError(f"cannot reach the Dask scheduler at {address} ({reason} within "
                         f"{SCHEDULER_TIMEOUT:g} s); start one with 'dask scheduler' or fix "
                         "--scheduler") from None
    with sock:  # over TCP a Dask scheduler sends its handshake first; Dask would wait forever
        try:
            first = sock.recv(1) if scheme == "tcp" else b"tls"
        except TimeoutError:
            first = None
        except OSError:  # reset
            first = b""
    if not first:
        why = f"no handshake within {SCHEDULER_TIMEOUT:g} s" if first is None else "it hung up"
        raise UsageError(f"{address} accepts connections but does not answer as a Dask "
                         f"scheduler ({why}); give the scheduler's port (8786 by default, "
                         "not the dashboard's)")
    return address


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, delay=1.0, file=sys.stderr, leave=False,
                dynamic_ncols=True, disable=LOGGER.getEffectiveLevel() > logging.INFO)


def _out_dir(path: str | None, default: str) -> Path:
    """The output folder, made if missing and checked to be writable."""
    out = Path(path or default)
    what = f"--out {out}" if path else f"the default output folder {out} (--out)"
    if out.exists() and not out.is_dir():
        raise UsageError(f"{what} is an existing file, not a folder; give a folder (it is made "
                         "if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise UsageError(f"{what} cannot be written ({exc.strerror or exc}); give a folder you "
                         "can write to") from None
    folder = OutputFolder(out)
    removed = folder.clear_previous()
    if removed:
        LOGGER.info("%s: removed the %d files of the previous run there (listed in %s; other "
                    "files are kept)", out, len(removed), MANIFEST)
    _WRITING.append(folder)
    return out


def _out_file(path: str, option: str) -> Path:
    """An output file whose folder exists (it is written later; see _write)."""
    out = Path(path)
    if out.is_dir():
        raise UsageError(f"{option} {out} is a folder; give a file name, e.g. "
                         f"{out / 'solvers.json'}")
    if not out.parent.is_dir():
        raise UsageError(f"{option} {out}: the folder {out.parent} does not exist; create it "
                         "or give another path")
    return out


def _write(option: str, path: Path, write: Callable[[Path], Any]) -> None:
    """``write(path)``, with an OSError reported as a one-line usage error."""
    try:
        write(path)
    except OSError as exc:
        raise UsageError(f"{option} {path} cannot be written ({exc.strerror or exc}); give a "
                         "path you can write to") from None


def _command_line(argv: Sequence[str] | None) -> str:
    args = sys.argv[1:] if argv is None else list(argv)
    return "nmpc-vpc " + " ".join(shlex.quote(a) for a in args)


# ---------------------------------------------------------------------------- commands
def cmd_solvers(args: argparse.Namespace) -> int:
    from .bench.report import text_table, write_json
    from .solvers import available_solvers, solver_info
    from .solvers.registry import builtin_solvers
    from .solvers.table import COLUMNS, LEGEND, readme_block, solver_rows

    json_path = _out_file(args.json, "--json") if args.json else None
    if args.update_readme:
        readme = _readme_section(Path(args.readme), "solvers")
    infos = [solver_info(n) for n in available_solvers(include_qpsolvers=args.qpsolvers)]
    if json_path is not None:
        _write("--json", json_path, lambda p: write_json([i.as_dict() for i in infos], p))
    print(text_table(solver_rows(infos, versions=True), [*COLUMNS, "version"]))
    print("\n" + textwrap.fill(LEGEND, 100))
    if args.update_readme:  # the built-ins only: what any installation has
        _update_readme(readme, "solvers", readme_block([solver_info(n)
                                                         for n in builtin_solvers()]))
    return 0


def _scenario_run(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The scenario of ``run`` / ``export-qps`` and the controller options given."""
    from .scenarios import get_scenario

    (args.scenario,) = check_names("scenario", [args.scenario])
    (args.solver,) = check_names("solver", [args.solver])
    if args.formulation:
        (args.formulation,) = check_names("formulation", [args.formulation])
    sc = get_scenario(args.scenario)
    _check_duration(args.duration, [sc], "--duration")
    terminal = getattr(args, "terminal_cost", None)
    if terminal == "none":  # no terminal cost, whatever the scenario's
        sc, terminal = sc.replace(controller={"terminal_cost": None}), None
    given = {"formulation": args.formulation, "horizon": args.horizon,
             "control_horizon": args.control_horizon, "terminal_cost": terminal}
    opts = {k: v for k, v in given.items() if v is not None}
    n = opts.get("horizon", sc.controller.get("horizon", 3))
    nu = opts.get("control_horizon", sc.controller.get("control_horizon", 2))
    if nu > n:
        raise UsageError(f"bad control horizon {nu}; it must be in [1, horizon = {n}]")
    return sc, opts


def cmd_run(args: argparse.Namespace) -> int:
    from .bench.machine import machine_info, machine_markdown
    from .bench.report import markdown_table, text_table
    from .simulate import simulate

    sc, opts = _scenario_run(args)
    out = _out_dir(args.out, f"results/run-{args.scenario}")
    duration = args.duration or sc.duration
    bar = _progress(round(duration / sc.dt), f"{args.scenario} {args.solver}")
    try:
        res = simulate(sc, solver=args.solver, solver_options={"tol": args.tol},
                       duration=duration, on_step=lambda k, K: bar.update(1), **opts)
    finally:
        bar.close()
    rows = res.metrics.rows()
    print(f"{res.label}: {res.input.shape[0]} steps")
    print(text_table([r[:2] for r in rows], ["metric", "value"]))
    print("(definitions in report.md)")
    path = res.save(out / "result.npz")
    figures = {} if args.no_plots else res.plot(out / "figures")
    report = ["# nmpc-vpc run", "", f"Command: `{args.command_line}`", "",
              f"Run: {res.label}, {res.input.shape[0]} steps of {res.meta['dt']} s.", "",
              markdown_table(rows, ["metric", "value", "definition"]), ""]
    report += [f"![{k}](figures/{p.name})" for k, p in figures.items()]
    report += ["", "## Machine", "", machine_markdown(machine_info())]
    (out / "report.md").write_text("\n".join(report) + "\n")
    print(f"wrote {path}, {out / 'report.md'} and {len(figures)} figures in {out}")
    return 0


def _resolve_bench(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, str]]:
    """Command-line values over suite-file values over defaults, and where each came
    from (``"--tol"`` or ``"suite file FILE: tol ="``, for messages)."""
    suite: dict[str, Any] = {}
    if args.suite:
        from .bench.suites import load_suite

        suite = load_suite(args.suite)
    out = dict(DEFAULTS)
    out.update(suite)
    where = {k: f"suite file {args.suite}: {k} =" for k in suite}
    for key in ("solvers", "scenarios", "formulations", "horizons", "control_horizon", "tol",
                "repeat", "seed", "duration", "warm", "python_step", "batch"):
        value = getattr(args, key, None)
        if value is not None:
            out[key] = value
            where[key] = "--" + key.replace("_", "-")
    return out, where


def cmd_bench(args: argparse.Namespace) -> int:
    from .solvers import available_solvers

    if args.qp_set and args.update_readme:
        raise UsageError("--update-readme writes the closed-loop head-to-head table; it does "
                         "not apply to --qp-set")
    cfg, where = _resolve_bench(args)
    if args.qp_set and int(cfg.get("batch", 1)) > 1:
        raise UsageError(f"{where.get('batch', '--batch')} {cfg['batch']}: batching steps "
                         "controllers in the closed loop; it does not apply to --qp-set")
    solvers = check_names("solver", _names(cfg, "solvers", where) if "solvers" in cfg
                             else available_solvers())
    if args.qp_set:
        from .bench.qpset import load_qp_set

        problems = load_qp_set(args.qp_set)  # FileFormatError: one line, exit 2
        return _bench_qp_set(args, cfg, where, solvers, problems,
                             _out_dir(args.out, "results/bench"))
    from .bench.closed_loop import RunConfig

    scenarios = check_names("scenario", _names(cfg, "scenarios", where))
    formulations = check_names("formulation", _names(cfg, "formulations", where))
    horizons = _check_horizons(str(cfg["horizons"]), int(cfg["control_horizon"]))
    from .scenarios import get_scenario

    _check_duration(cfg.get("duration"), [get_scenario(n) for n in scenarios],
                    where.get("duration", "--duration"))
    repeat = int(cfg["repeat"])
    options = {"compiled_step": False} if cfg.get("python_step") else {}
    configs = [RunConfig(sc, s, f, n, nu, float(cfg["tol"]), bool(cfg["warm"]), r,
                         int(cfg["seed"]), cfg.get("duration"), dict(options),
                         int(cfg["batch"]))
               for sc in scenarios
               for f, n, nu in _bench_shapes(get_scenario(sc), formulations, horizons,
                                             int(cfg["control_horizon"]), where)
               for s in solvers for r in range(repeat)]
    if args.update_readme:
        _bench_readme(args)
    if args.scheduler is not None:
        args.scheduler = check_scheduler(args.scheduler)
    return _bench_closed_loop(args, configs, _out_dir(args.out, "results/bench"))


def _bench_shapes(sc: Any, formulations: list[str], horizons: list[int], nu: int,
                  where: dict[str, str]) -> list[tuple[str, int, int]]:
    """The (formulation, N, Nu) a scenario is benchmarked with: every combination for a
    tracking scenario; for one that states its Problem, the real-time iteration only
    and its own horizons unless --horizons / --control-horizon were given."""
    if sc.problem is None:
        return [(f, n, nu) for f in formulations for n in horizons]
    own_n, own_nu = sc.problem.N, sc.problem.Nu
    ns = horizons if "horizons" in where else [own_n]
    return [("rti", n, min(nu, n) if "control_horizon" in where
             else (n if own_nu == own_n else min(own_nu, n))) for n in ns]


def _bench_closed_loop(args: argparse.Namespace, configs, out: Path) -> int:
    import numpy as np

    from .bench.closed_loop import COLUMNS
    from .bench.machine import machine_info
    from .bench.report import (
        CLOSED_LOOP_HEADER,
        closed_loop_markdown,
        closed_loop_table,
        horizon_figure,
        save_figure,
        text_table,
        tracking_figure,
        write_csv,
        write_json,
    )
    from .bench.sweep import run_configs
    from .metrics import steady
    from .plots import timing_figure

    bar = _progress(len(configs), "bench")
    try:
        outcomes = run_configs(configs, jobs=args.jobs, scheduler=args.scheduler,
                               progress=bar.update, timeout=SCHEDULER_TIMEOUT)
    except ConnectionError as exc:  # the scheduler went away, or is not a Dask scheduler
        if args.scheduler is None:
            raise
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    rows = [o[0] for o in outcomes]
    print(text_table(closed_loop_table(rows), CLOSED_LOOP_HEADER))
    if args.profile:
        _print_profile(rows)
    machine = machine_info()
    write_csv(rows, COLUMNS, out / "results.csv")
    write_json({"machine": machine, "command": args.command_line,
                "configs": [c.as_dict() for c in configs], "rows": rows}, out / "results.json")
    np.savez_compressed(out / "series.npz", **{
        f"{i}__{k}": v for i, (_, s) in enumerate(outcomes) for k, v in s.items()})
    plots = []
    groups: dict[tuple, dict[str, Any]] = {}
    for (row, series), cfg in zip(outcomes, configs, strict=True):
        if series:
            key = (cfg.scenario, cfg.formulation, cfg.horizon)
            kind = "compiled" if row.get("compiled_step") else "Python"
            label = f"{cfg.solver} ({kind} step)" + (f" r{cfg.repeat}" if cfg.repeat else "")
            groups.setdefault(key, {})[label] = series
    for (sc, form, n), series in groups.items():
        name = f"step_times_{sc}_{form}_N{n}.png"
        save_figure(timing_figure({k: steady(s["step_time"]) for k, s in series.items()},
                                  f"Per-step time after the first step: {sc}, {form}, N = {n}"
                                  "\n(compiled: one kernel call per step; Python: the Python "
                                  "step)"), out / name)
        plots.append(name)
        name = f"tracking_{sc}_{form}_N{n}.png"
        save_figure(tracking_figure(series, f"Position error: {sc}, {form}, N = {n}"),
                    out / name)
        plots.append(name)
    if len({c.horizon for c in configs}) > 1:
        for sc in sorted({c.scenario for c in configs}):
            for form in sorted({c.formulation for c in configs}):
                sel = [r for r in rows if r["scenario"] == sc and r["formulation"] == form]
                name = f"horizon_{sc}_{form}.png"
                save_figure(horizon_figure(sel, f"Step time vs horizon: {sc}, {form}"),
                            out / name)
                plots.append(name)
    (out / "report.md").write_text(closed_loop_markdown(rows, machine, args.command_line,
                                                        plots))
    if args.update_readme:
        from .bench.report import head_to_head_markdown

        _update_readme(_bench_readme(args), Path(args.suite).stem,
                       head_to_head_markdown(rows, machine, args.command_line))
    failed = sum(1 for r in rows if r["error"])
    print(f"wrote {out / 'results.csv'}, results.json, report.md and {len(plots)} plots in "
          f"{out}" + (f"; {failed} runs failed (see the error column)" if failed else ""))
    return 0


def _readme_section(readme: Path, name: str) -> Path:
    """``readme``, checked to hold the section ``<!-- NAME:begin -->`` ... ``end``."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    try:
        text = readme.read_text(encoding="utf-8") if readme.is_file() else ""
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{readme} cannot be read ({exc})") from None
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise UsageError(f"{readme} has no section {begin} ... {end} (once each, in that "
                         "order); give the file with --readme")
    return readme


def _bench_readme(args: argparse.Namespace) -> Path:
    """The README bench --update-readme rewrites (its section is named by --suite)."""
    if not args.suite:
        raise UsageError("--update-readme needs --suite (its name marks the README section)")
    return _readme_section(Path(args.readme), Path(args.suite).stem)


def _update_readme(readme: Path, name: str, block: str) -> None:
    """Write ``block`` between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` (the
    section :func:`_readme_section` checked)."""
    from .bench.report import marked_section

    text = marked_section(readme.read_text(encoding="utf-8"), name, block, where=str(readme))
    _write("--readme", readme, lambda p: p.write_text(text, encoding="utf-8"))
    print(f"updated {readme}")


def _print_profile(rows: list[dict[str, Any]]) -> None:
    from .bench.report import text_table, us

    table = []
    for r in rows:
        if r["error"]:
            continue
        total = r["step_time_median"]
        check = r["check_time_median"]
        parts = [r["build_time_median"], r["solve_time_median"] - check, check,
                 r["glue_time_median"]]
        table.append([r["run_id"], "compiled" if r["compiled_step"] else "Python", us(total),
                      *(f"{us(p)} ({p / total:.0%})" for p in parts)])
    print("\nWhere the time goes (medians per step; solver: the back-end's update and solve, "
          "check: our KKT residuals, glue: the rest of the step):")
    print(text_table(table, ["run", "step", "step [us]", "build [us]", "solver [us]",
                             "check [us]", "glue [us]"]))


def _bench_qp_set(args: argparse.Namespace, cfg: dict[str, Any], where: dict[str, str],
                  solvers: list[str], problems: list[tuple[str, Any]], out: Path) -> int:
    from .bench.machine import machine_info
    from .bench.qpset import (
        COLUMNS,
        aggregate,
        performance_profiles,
        run_qp_set,
        sequence_reason,
    )
    from .bench.report import (
        QPSET_HEADER,
        profile_figure,
        qpset_markdown,
        qpset_table,
        save_figure,
        text_table,
        write_csv,
        write_json,
    )

    tol, repeat = float(cfg["tol"]), int(cfg["repeat"])
    reason = sequence_reason(problems)
    if "warm" in where:  # --warm, --cold or the suite file's choice
        warm = bool(cfg["warm"])
        given = where["warm"].rstrip(" =") if where["warm"] != "--warm" else \
            "--warm" if warm else "--cold"
        mode = f"{'warm' if warm else 'cold'} ({given})"
        if warm and reason is not None:
            mode += ("; warm starts only between consecutive QPs of the same shape, "
                     f"the files are not a sequence: {reason}")
    else:
        warm = reason is None
        mode = ("warm: the files form a sequence (--cold to solve each from scratch)" if warm
                else f"cold: the files are not a sequence, {reason} (--warm to carry warm "
                     "starts between consecutive QPs of the same shape)")
    bar = _progress(len(problems) * len(solvers) * repeat, "qp-set")
    try:
        rows = run_qp_set(problems, solvers, tol=tol, repeat=repeat, warm=warm,
                          on_solve=lambda: bar.update(1))
    finally:
        bar.close()
    stats = aggregate(rows, tol)
    print(f"{len(problems)} QPs from {args.qp_set}, tol = {tol:g}; {mode}")
    print(text_table(qpset_table(stats), QPSET_HEADER))
    machine = machine_info()
    write_csv(rows, COLUMNS, out / "qpset_results.csv")
    write_json({"machine": machine, "command": args.command_line, "tol": tol, "stats": stats,
                "rows": rows}, out / "qpset_results.json")
    taus, profiles = performance_profiles(rows)
    save_figure(profile_figure(taus, profiles, f"Performance profiles ({len(problems)} QPs)"),
                out / "performance_profiles.png")
    (out / "qpset_report.md").write_text(
        qpset_markdown(stats, machine, args.command_line, tol, ["performance_profiles.png"],
                       mode=mode))
    print(f"wrote qpset_results.csv, qpset_results.json, qpset_report.md and "
          f"performance_profiles.png in {out}")
    return 0


def cmd_export_qps(args: argparse.Namespace) -> int:
    from .bench.report import write_json
    from .simulate import simulate

    sc, opts = _scenario_run(args)
    out = _out_dir(args.out, f"results/qps-{args.scenario}")
    res = simulate(sc, solver=args.solver, duration=args.duration, record_qps=True, **opts)
    index = []
    for k, qp in enumerate(res.qps):
        if qp is None:  # data not finite (the step's StepInfo says so): nothing to save
            continue
        if k % args.every == 0:
            path = qp.save(out / f"{sc.name}_{res.meta['formulation']}_{k:05d}")
            index.append({"file": path.name, "step": k, "t": float(res.time[k])})
    write_json({"scenario": sc.name, "meta": res.meta, "qps": index}, out / "index.json")
    print(f"wrote {len(index)} QPs to {out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .bench.demo import run_demo

    out = _out_dir(args.out, "results/demo")
    run_demo(out, quick=args.quick, command=args.command_line, echo=print)
    return 0


# ---------------------------------------------------------------------------- parser
_EPILOGS = {
    "solvers": "examples:\n  nmpc-vpc solvers\n  nmpc-vpc solvers --qpsolvers --json solvers.json",
    "run": "examples:\n  nmpc-vpc run paper-circle\n"
           "  nmpc-vpc run paper-figure8 --solver vpcdnn --formulation paper --out out/fig8\n"
           "  nmpc-vpc run paper-figure8 --terminal-cost riccati --horizon 3",
    "demo": "examples:\n  nmpc-vpc demo\n  nmpc-vpc demo --out out/demo --quick",
    "bench": "examples:\n  nmpc-vpc bench --solvers daqp,osqp,vpcdnn --horizons 3,20\n"
             "  nmpc-vpc bench --suite benchmarks/suites/paper.toml --out out/paper\n"
             "  nmpc-vpc bench --horizons 3,10,20,50 --formulations ltv,rti --jobs 2\n"
             "  nmpc-vpc bench --qp-set out/qps --solvers daqp,clarabel,vpcdnn\n"
             "  nmpc-vpc bench --scheduler tcp://127.0.0.1:8786 --repeat 3\n"
             "  nmpc-vpc bench --solvers daqp --horizons 3 --profile",
    "export-qps": "examples:\n  nmpc-vpc export-qps paper-figure8 --out out/qps\n"
                  "  nmpc-vpc export-qps paper-circle --out out/qps --every 10 "
                  "--formulation rti",
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nmpc-vpc`` (exposed for documentation and tests)."""
    from . import __version__
    from .scenarios import available_scenarios

    scenarios = f"one of {', '.join(available_scenarios())} (case does not matter)"
    raw = HelpFormatter
    parser = Parser(prog="nmpc-vpc", formatter_class=raw,
                     description="Nonlinear MPC with pluggable QP solvers; reproduces and "
                     "corrects Hu et al. (2019).")
    parser.add_argument("--version", action="version", version=f"nmpc-vpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    def command(name: str, help_: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_, epilog=_EPILOGS[name],
                           formatter_class=raw)
        p.set_defaults(func=func)
        p.add_argument("-q", "--quiet", action="store_true",
                       help="no progress bars and no notices (a one-time compilation, the "
                            "previous run's files replaced) on standard error")
        return p

    p = command("solvers", "list the solver registry with versions and capabilities",
                cmd_solvers)
    p.add_argument("--qpsolvers", action="store_true",
                   help="also list the solvers reachable as qpsolvers:<name>")
    p.add_argument("--json", metavar="FILE", help="also write the table as JSON")
    p.add_argument("--update-readme", action="store_true",
                   help="write the table of the built-in solvers into --readme (its "
                        "<!-- solvers:begin/end --> section)")
    p.add_argument("--readme", default="README.md", metavar="FILE",
                   help="the README --update-readme rewrites (default README.md)")

    p = command("run", "one closed-loop run: summary table, figures, result file, report",
                cmd_run)
    p.add_argument("scenario", help=scenarios)
    p.add_argument("--solver", default="daqp", help="any registered solver (default daqp)")
    p.add_argument("--formulation", help="paper, ltv or rti (default: the scenario's, rti)")
    p.add_argument("--horizon", type=positive(int), help="prediction horizon N")
    p.add_argument("--control-horizon", type=positive(int),
                   help="control horizon Nu <= N")
    p.add_argument("--terminal-cost", choices=["none", "riccati"],
                   help="none, or riccati: e_N' P e_N with P from the Riccati equation "
                        "(default: the scenario's)")
    p.add_argument("--duration", type=positive(float),
                   help="seconds, at least one control step (default: the scenario's)")
    p.add_argument("--tol", type=positive(float), default=1e-6,
                   help="QP tolerance (default 1e-6)")
    p.add_argument("--out", help="output folder (default results/run-SCENARIO)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")

    p = command("demo", "reproduce the paper on its scenarios: figures, claims, report",
                cmd_demo)
    p.add_argument("--out", help="output folder (default results/demo)")
    p.add_argument("--quick", action="store_true", help="short runs (for tests)")

    p = command("bench", "solvers head to head, in the closed loop or on a QP set", cmd_bench)
    p.add_argument("--solvers", help="comma-separated (default: all available)")
    p.add_argument("--scenarios", help=f"comma-separated (default {DEFAULTS['scenarios']})")
    p.add_argument("--formulations", help="comma-separated paper,ltv,rti (default ltv)")
    p.add_argument("--horizons", help="comma-separated, e.g. 3,10,20,50 (default 3,20)")
    p.add_argument("--control-horizon", type=positive(int),
                   help="Nu for every horizon (default 2, the paper's)")
    p.add_argument("--tol", type=positive(float), help="QP tolerance (default 1e-6)")
    warm = p.add_mutually_exclusive_group()
    warm.add_argument("--warm", dest="warm", action="store_true", default=None,
                      help="warm starts and workspace reuse (default)")
    warm.add_argument("--cold", dest="warm", action="store_false", default=None,
                      help="every QP solved from scratch")
    p.add_argument("--python-step", action="store_true", default=None,
                   help="every controller steps through Python (compiled_step=False), so "
                        "that all solvers run the same glue; by default DAQP and vpcdnn "
                        "run the compiled step")
    p.add_argument("--repeat", type=positive(int), help="runs per configuration")
    p.add_argument("--batch", type=positive(int), metavar="B",
                   help="B controllers per configuration, stepped together "
                        "(nv.ControllerBatch): the row is controller 0's run, and its "
                        "throughput B control steps per batched call (default 1)")
    p.add_argument("--seed", type=positive(int, zero=True),
                   help="noise seed, >= 0 (recorded)")
    p.add_argument("--duration", type=positive(float),
                   help="seconds per run (default: the scenario's)")
    p.add_argument("--qp-set", metavar="PATH",
                   help="benchmark on a folder of qpsolvers .npz QPs instead")
    p.add_argument("--suite", metavar="FILE", help="a suite file (benchmarks/suites/*.toml)")
    p.add_argument("--jobs", type=positive(int), default=1,
                   help="local processes for independent runs (default 1)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster, tcp://HOST:PORT (e.g. "
                        "tcp://127.0.0.1:8786; checked before the runs, 5 s timeout)")
    p.add_argument("--profile", action="store_true",
                   help="print where the time of a step goes (build / solve / glue)")
    p.add_argument("--update-readme", action="store_true",
                   help="write the head-to-head table into --readme (section named by --suite)")
    p.add_argument("--readme", default="benchmarks/README.md", metavar="FILE",
                   help="the README --update-readme rewrites (default benchmarks/README.md)")
    p.add_argument("--out", help="output folder (default results/bench)")

    p = command("export-qps", "write the QPs of a closed-loop run as qpsolvers .npz files",
                cmd_export_qps)
    p.add_argument("scenario", help=scenarios)
    p.add_argument("--out", help="output folder (default results/qps-SCENARIO)")
    p.add_argument("--solver", default="daqp", help="solver of the run (default daqp)")
    p.add_argument("--formulation", help="paper, ltv or rti")
    p.add_argument("--horizon", type=positive(int))
    p.add_argument("--control-horizon", type=positive(int))
    p.add_argument("--duration", type=positive(float), help="seconds")
    p.add_argument("--every", type=positive(int), default=1,
                   help="keep every k-th QP (default 1)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nmpc-vpc`` console script."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        print(unrecognized(parser, getattr(args, "command", None), extra), file=sys.stderr)
        return 2
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    args.command_line = _command_line(argv)
    try:
        with notices_shown(not args.quiet):  # compilation, replaced outputs (notices.py)
            return func(args)
    except (UsageError, NmpcVpcError) as exc:
        print(f"nmpc-vpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    finally:  # what this run wrote, for the next run into the same folder (outputs.py)
        while _WRITING:
            _WRITING.pop().record(args.command_line)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
