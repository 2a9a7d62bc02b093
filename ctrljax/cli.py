"""Command line: ``ctrljax simulate | params | feasibility | sweep | tune``.

Bad input exits with code 2 and one line naming the parameter, the value and the fix; an
output folder is written through a temporary sibling and renamed, so nothing partial is left.
Building the parser imports nothing heavy: JAX, the sweep and the tuner load inside the
sub-command that needs them, so ``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from .params import CONTROLLERS, ParameterError, parse_assignment


def _fail(message: str) -> "NoReturn":  # noqa: F821
    print(f"ctrljax: error: {message}", file=sys.stderr)
    raise SystemExit(2)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        _fail(message)


def _add_common(p):
    p.add_argument("--example", required=True, help="ex1 | ex1-feasible | ex2")
    p.add_argument("--config", default=None, help="TOML file overriding the example's parameters")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter by name, e.g. --set gamma[1,2]=2 (1-based indices)")


def cmd_simulate(args) -> int:
    from .config import load_config
    from .io import commit_dir, discard_dir
    from .plots import write_figures
    from .simulate import initial_error_problem, simulate

    if any(parse_assignment(text)[0] == "controller" for text in args.sets):
        raise ParameterError("--set controller=...: choose the controller with --controller (paper | lf-ppc | lf-dsc | all)")
    controllers = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    for ctrl in controllers:  # every input check before anything is written
        cfg = load_config(args.example, args.config, args.sets, ctrl)
        if args.t1 is not None:
            cfg.with_overrides((), t1=args.t1)
        problem = initial_error_problem(cfg)
        if problem:
            raise ParameterError(problem)
    out, staging = _stage(args.out, marker="metrics.json")
    try:
        results = {}
        for ctrl in controllers:
            res = simulate(args.example, controller=ctrl, config_file=args.config, overrides=args.sets, t1=args.t1)
            results[ctrl] = res
            _print_summary(res)
        with _writing(args.out):
            for ctrl, res in results.items():
                res.save(staging if len(controllers) == 1 else staging / ctrl)
            if len(controllers) > 1:   # the top-level files describe the paper's controller
                for name in ("trajectory.npz", "metrics.json"):
                    shutil.copy(staging / "paper" / name, staging / name)
            figures = write_figures(results, staging)
            commit_dir(staging, out)
        print(f"wrote {args.out}/trajectory.npz, metrics.json and {len(figures)} figures")
    finally:
        discard_dir(staging)   # a no-op once committed
    failed = [res for res in results.values() if not res.success]
    for res in failed:
        print(f"ctrljax: {res.options.controller}: {res.status}: {res.status_message}", file=sys.stderr)
    return 1 if (args.strict and failed) else 0


def _stage(out_arg: str, marker: str):
    """(out, staging folder beside it), refusing an --out that is a file or a foreign folder."""
    from .io import staging_dir

    out = Path(out_arg).resolve()
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out_arg!r} is a file; give a folder (nothing was written)")
    if out.is_dir() and any(out.iterdir()) and not (out / marker).is_file():
        raise ParameterError(
            f"--out {out_arg!r} is a non-empty folder that holds no ctrljax result ({marker}); choose a new folder "
            f"(an earlier result folder is replaced whole; nothing was touched)"
        )
    with _writing(out_arg):
        return out, staging_dir(out)


class _writing:
    """Turn an OSError while writing the outputs into a one-line error naming --out."""

    def __init__(self, out_arg: str):
        self.out_arg = out_arg

    def __enter__(self):
        return self

    def __exit__(self, typ, err, tb):
        if typ is not None and issubclass(typ, OSError):
            where = f" ({err.filename})" if getattr(err, "filename", None) else ""
            raise ParameterError(
                f"--out {self.out_arg!r}: cannot write there: {err.strerror or err}{where}; free space or choose a "
                f"writable folder (nothing was written to --out)"
            ) from None
        return False


def _print_summary(res) -> None:
    m = res.metrics
    parts = [f"{res.example}/{res.options.controller}: {res.status}", f"steps={m['num_steps']}", f"wall={m['wall_time_s']:.1f}s"]
    for o in m["outputs"]:
        parts.append(f"{o['output']}: max|e|/bound={o['max_funnel_ratio']:.3f} final|e|={o['final_abs_e']:.2e} max|u|={o['max_abs_u']:.3g}")
    print("  ".join(parts))


def cmd_params(args) -> int:
    from .config import load_config, param_table

    cfg = load_config(args.example, args.config, args.sets)
    rows = param_table(cfg)
    width = max(len(r[0]) for r in rows)
    section = None
    for name, sec, value, meaning in rows:
        if sec != section:
            print(f"[{sec}]")
            section = sec
        print(f"  {name:<{width}}  {value:<40}  {meaning}")
    return 0


def cmd_feasibility(args) -> int:
    from .config import load_config
    from .feasibility import reference_feasibility

    cfg = load_config(args.example, args.config, args.sets)
    t1 = cfg.with_overrides((), t1=args.t1).options.t1 if args.t1 is not None else cfg.options.t1
    if not args.out:
        print(reference_feasibility(cfg, t1=t1).summary())
        return 0
    from .io import commit_dir, discard_dir

    out, staging = _stage(args.out, marker="feasibility.json")
    try:
        rep = reference_feasibility(cfg, t1=t1)
        print(rep.summary())
        with _writing(args.out):
            rep.save(staging)
            commit_dir(staging, out)
    finally:
        discard_dir(staging)
    print(f"wrote {args.out}/feasibility.json and feasibility.png")
    return 0


def cmd_sweep(args) -> int:
    from .sweep import run_sweep

    if args.chunk is not None and args.chunk <= 0:
        raise ParameterError(f"--chunk {args.chunk}: must be an integer >= 1 (runs per vmapped solve)")
    kw = dict(resume=args.resume, chunk=args.chunk, devices=args.devices, progress=not args.no_progress, plots=not args.no_plots,
              format=args.format)
    if args.dask is None:
        run_sweep(args.config, args.out, **kw)
    else:
        from .cluster import connect
        from .sweep import load_sweep

        load_sweep(args.config, chunk=args.chunk)   # a bad config fails before a cluster is started
        with connect(args.dask) as client:
            run_sweep(args.config, args.out, client=client, **kw)
    print(f"wrote {args.out}/results.{'zarr' if args.format == 'zarr' else 'nc'}, summary.json" + ("" if args.no_plots else " and plots/"))
    return 0


def cmd_tune(args) -> int:
    from .tuning import tune

    res = tune(args.config, args.out, resume=args.resume, progress=not args.no_progress,
               baseline=False if args.no_baseline else None, finish=args.finish)
    v = res.metrics["validation"]
    print(f"ctrljax tune: {res.stop_reason}")
    print(
        f"validation objective {v['before']['objective']:.4g} -> {v['after']['objective']:.4g}; "
        f"ISE_normalised {v['before']['ISE_normalised']:.4g} -> {v['after']['ISE_normalised']:.4g} "
        f"({v['change']['ISE_normalised_pct']:+.1f}%); max|u| {v['before']['max_abs_u']:.4g} -> "
        f"{v['after']['max_abs_u']:.4g} ({v['change']['max_abs_u_pct']:+.1f}%)"
    )
    if res.cma is not None:
        c = res.metrics["comparison"]
        print(f"CMA-ES: final validation objective {c['cma_final_val_objective']:.4g} after {c['cma_sims']} simulations; "
              f"gradient reached it after {c['gradient_sims_to_reach_cma']} simulations")
        if c.get("cma_best_val_objective") is not None and c["cma_best_val_objective"] < c["cma_final_val_objective"]:
            print(f"CMA-ES: best validation objective {c['cma_best_val_objective']:.4g} (before its final point); "
                  f"gradient reached it after {c['gradient_sims_to_reach_cma_best']} simulations")
    print(f"wrote {res.out_dir}/tuned.toml, history.json, history.csv, metrics.json, figures")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="ctrljax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"ctrljax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("simulate", help="run one closed loop (or all three controllers) and write results")
    _add_common(p)
    p.add_argument("--controller", default="paper", choices=list(CONTROLLERS) + ["all"])
    p.add_argument("--t1", type=float, default=None, help="horizon in seconds (default: the example's, 20 s)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--strict", action="store_true", help="exit 1 when a run did not end ok (results are still written)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("params", help="list every parameter with its value and meaning")
    _add_common(p)
    p.set_defaults(func=cmd_params)
    p = sub.add_parser("feasibility", help="continue the exact-tracking internal state along the reference (E6)")
    _add_common(p)
    p.add_argument("--t1", type=float, default=None)
    p.add_argument("--out", default=None)
    p.set_defaults(func=cmd_feasibility)
    p = sub.add_parser("sweep", help="batched Monte Carlo / grid sweep from a TOML config (see docs/sweeps.md)")
    p.add_argument("config", help="sweep config TOML (see sweeps/)")
    p.add_argument("--out", required=True, help="output folder (refused if it exists, unless --resume)")
    p.add_argument("--resume", action="store_true", help="continue a sweep in --out, skipping finished chunks")
    p.add_argument("--chunk", type=int, default=None, help="runs per vmapped solve (default: [sweep].chunk or 64)")
    p.add_argument("--devices", type=int, default=None,
                   help="number of local JAX devices to shard over (default: all; with --dask: per chunk on a worker, default 1)")
    p.add_argument("--dask", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="solve the chunks as Dask tasks: on N local worker processes, or on the cluster of that scheduler")
    p.add_argument("--format", choices=["netcdf", "zarr"], default="netcdf",
                   help="results.nc (default) or results.zarr, written chunk by chunk (sweeps bigger than memory; ctrljax[zarr])")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("tune", help="tune design parameters by gradient through diffrax (optax), with a CMA-ES baseline")
    p.add_argument("config", help="tuning config TOML (e.g. sweeps/tune_ex1_ise.toml; which one: docs/tuning.md)")
    p.add_argument("--out", required=True, help="output folder (checkpoint, history, tuned.toml, figures)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz (and the CMA-ES baseline from DIR/cma_checkpoint.pkl)")
    p.add_argument("--finish", action="store_true",
                   help="no more iterations: end the run in --out from its checkpoint (best validated iterate so far) and write "
                        "tuned.toml, metrics.json and figures, e.g. after stopping a long run (--resume continues it later)")
    p.add_argument("--no-baseline", action="store_true", help="skip the CMA-ES baseline even if the config asks for it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune)
    return parser


def main(argv=None, handle_signals=None) -> int:
    """Run the command line; ``handle_signals`` (default: only when ``argv`` is None, i.e. as the
    ``ctrljax`` program) installs :func:`ctrljax.io.install_signal_cleanup`."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ._float64 import float64  # after parsing: --help and --version load no JAX

    if handle_signals if handle_signals is not None else argv is None:
        from .io import install_signal_cleanup

        install_signal_cleanup()
    try:
        return int(float64(args.func)(args) or 0)
    except ParameterError as err:
        _fail(str(err))
    except OSError as err:   # any other file a command could not read or write
        path = f" {err.filename!r}" if getattr(err, "filename", None) else ""
        _fail(f"cannot access{path}: {err.strerror or err}; check the path, its permissions and the free space")
    except KeyboardInterrupt:
        print("ctrljax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
