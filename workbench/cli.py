"""The ``workbench`` command line (``docs/formats.md``).

Exit status 0 on success, 2 on bad input with a one-line message on stderr
(never a traceback for a user mistake), 3 when ``reconstruct`` wrote a result
that did not reach the noise floor, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

from workbench import __version__
from workbench.core.errors import InputError
from workbench.fit.noise_floor import ACCEPT_P, describe
from workbench.io.atomic import write_json_atomic, write_text_atomic
from workbench.io.case import PARAMETERS, check_de, load_case
from workbench.io.case_keys import DE_STARTS
from workbench.io.samples import sample_cases

# The layers a command runs (methods, simulation, campaign, viz, app) are
# imported inside the command's function: they load numba, skyfield, bokeh,
# panel and dask, seconds of start-up that `workbench --help`, a usage error
# or another command should not wait for.


#: Exit status of ``reconstruct`` when the result is written but the fit did
#: not reach the noise floor (the result's ``floor_reached`` is false).
EXIT_ABOVE_FLOOR = 3


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        # epilogs keep their lines: each command's --help ends with an example
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        # argparse prints usage + message and exits 2: keep it one line
        sys.stderr.write(f"workbench: error: {message}\n")
        raise SystemExit(2)


def build_parser():
    p = _Parser(prog="workbench", description="Attitude reconstruction workbench.",
                epilog=example("workbench samples", "workbench reconstruct aist-like --out out/result.json",
                               "workbench COMMAND --help"))
    p.add_argument("--version", action="version", version=f"workbench {__version__}")
    # not required: `workbench` alone prints this usage (main)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("simulate", help="make synthetic telemetry and truth.json from a case's [truth]",
                       epilog=example("workbench simulate aist-like --out out/aist-like --seed 1 --noise 0.01"))
    s.add_argument("case", type=Path, help=CASE_HELP)
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument("--seed", type=int, default=None, help="noise seed (default: [de].seed)")
    s.add_argument("--noise", type=float, default=0.01, help="current noise sigma, A (default 0.01)")
    s.add_argument("--loss-of-lock", type=float, default=None,
                   help="method gnss: probability of losing a visible satellite at an epoch "
                        "(default [gnss].loss_of_lock)")
    s.add_argument("--shadow-radius-km", type=float, default=None,
                   help="method solar: radius of the Earth casting the shadow, km (default the model's "
                        "6371; 6378.137 is the equatorial radius of other tools)")
    s.add_argument("--spikes", type=int, default=0,
                   help="method solar: number of spiked currents added at random lit samples (default 0)")
    s.add_argument("--spike-size", type=float, default=0.3, help="size of a spike, A (default 0.3)")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("reconstruct", help="fit the attitude motion to the case's telemetry",
                       epilog=RECONSTRUCT_EXIT_STATUS + "\n\n" + example(
                           "workbench reconstruct aist-like --out out/result.json --history out/attitude.csv",
                           "workbench reconstruct aist-like --max-generations 50 --population 30 --restarts 0"))
    r.add_argument("case", type=Path, help=CASE_HELP)
    r.add_argument("--telemetry", type=Path, default=None, help="telemetry file (overrides [telemetry].file)")
    r.add_argument("--out", type=Path, default=None,
                   help="result JSON (default: result.json beside the case; NAME-result.json in the "
                        "current folder for a bundled sample)")
    r.add_argument("--report", type=Path, default=None, help="also write a self-contained HTML report")
    r.add_argument("--history", type=Path, default=None, metavar="FILE.csv",
                   help="also write the attitude history CSV (time, quaternion, Euler angles, body rates "
                        "on the model grid; the app's Attitude history CSV download)")
    r.add_argument("--seed", type=int, default=None,
                   help="DE seed, >= 0 (overrides [de].seed; free tumbler: [tumbler].seed)")
    r.add_argument("--population", type=int, default=None, metavar="N",
                   help="DE population size, the members of each generation (not a multiplier per "
                        "parameter), >= 5 (overrides [de].population; free tumbler: [tumbler].population)")
    r.add_argument("--max-generations", type=int, default=None, metavar="N",
                   help="generations per DE run at most, >= 1 (overrides [de].max_generations; free "
                        "tumbler: [tumbler].max_generations, per continuation stage)")
    r.add_argument("--restarts", type=int, default=None, metavar="N",
                   help="further DE runs at most after the first, >= 0 (0: one run); a run that "
                        "reaches the noise floor (free tumbler: agrees with an earlier one) ends the "
                        "search. Sets the case's restarts, which counts every run, to N + 1")
    r.add_argument("--start", choices=DE_STARTS, default=None,
                   help="method S: how the search starts (overrides [de].start): sun-vector, the Sun "
                        "direction per lit sample fitted by the dynamics, with DE only when that misses "
                        "the noise floor (the default); de, the DE search alone")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--aem", type=Path, default=None,
                   help="also write the attitude as a CCSDS AEM (KVN), relative to GCRS (the free tumbler: "
                        "its Sun frame)")
    r.set_defaults(func=cmd_reconstruct)
    x = sub.add_parser("export", help="write a result JSON's attitude as a CCSDS Attitude Ephemeris Message",
                       epilog=example("workbench export result.json --aem result.aem",
                                       "workbench export result.json --aem result-rsw.aem --frame orbital"))
    x.add_argument("result", type=Path, help="a result JSON (workbench reconstruct --out, the app's download)")
    x.add_argument("--aem", type=Path, required=True, help="the AEM file to write (KVN, CCSDS 504.0-B-2)")
    x.add_argument("--frame", choices=("gcrs", "orbital"), default=None,
                   help="REF_FRAME_A: gcrs (GCRF, the default) or orbital (RSW, the orbital frame); a "
                        "free-tumbler result has neither and is written in its own frame INERTIAL_SUN")
    x.set_defaults(func=cmd_export)
    _add_campaign_commands(sub)
    d = sub.add_parser("samples", help="list the bundled sample cases (their names work as CASE)",
                       epilog=example("workbench samples"))
    d.set_defaults(func=cmd_samples)
    return p


#: Help of every command's CASE argument.
CASE_HELP = "a case file, or the name of a bundled sample (workbench samples lists them)"

#: The exit statuses of ``workbench reconstruct`` (its --help).
RECONSTRUCT_EXIT_STATUS = """\
exit status:
  0    the fit reached the noise floor
  2    bad input or a bad option (one line on stderr; refused before any fit)
  3    the fit did not reach the noise floor (the result is still written)
  130  interrupted with Ctrl-C (the best result so far is written)"""


def example(*commands):
    """The epilog that ends a command's ``--help``: its example command lines."""
    return "example" + ("s" if len(commands) > 1 else "") + ":\n" + "\n".join(f"  {c}" for c in commands)


def check_output(path, given, folder=False):
    """Refuse an output that cannot be written, before any work.

    ``path`` is a file whose folder must exist, or with ``folder`` a folder
    the command makes (with its parents). Raises :class:`InputError` naming
    ``given`` (the option and the path as the user typed them) when the
    folder is missing, is not a folder or is not writable; writability is
    tried, not inferred from permission bits (a read-only file system, or
    root, defeat those).
    """
    path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            raise InputError("exists and is not a folder", given)
        target = path
        while not target.exists() and target != target.parent:
            target = target.parent      # the nearest existing folder must take the new ones
    else:
        if path.is_dir():
            raise InputError("is a folder: give a file name", given)
        target = path.parent
        if not target.exists():
            raise InputError(f"the folder {target} does not exist", given)
    if not target.is_dir():
        raise InputError(f"{target} is not a folder", given)
    try:
        fd, probe = tempfile.mkstemp(dir=target, prefix=".workbench-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"the folder {target} is not writable ({e.strerror or e})", given) from None


def check_input_file(path, option):
    """Refuse an input file an option names that is missing or not a file (one line naming the option)."""
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", f"{option} {path}")
    if not path.is_file():
        raise InputError("not a file", f"{option} {path}")


def case_path(arg):
    """The case file ``arg`` names: the path itself, or the bundled sample of
    that name when no such file exists (``workbench reconstruct aist-like``)."""
    path = Path(arg)
    if path.exists() or len(path.parts) != 1:
        return path
    return sample_cases().get(str(path), path)


def cmd_samples(args):
    from workbench.methods import method_of

    for name, path in sample_cases().items():
        case = load_case(path)
        method = method_of(case)
        print(f"{name:14s} method {method.letter} ({method.label}): {path}")
    return 0


def cmd_simulate(args):
    check_output(args.out, f"--out {args.out}", folder=True)
    from workbench.methods import method_of
    from workbench.simulation import simulate, simulate_gnss, write_simulation

    case = load_case(case_path(args.case))
    if method_of(case).letter == "G":
        sim = simulate_gnss(case, seed=args.seed, loss_of_lock=args.loss_of_lock)
        tel, truth = write_simulation(sim, args.out)
        n = sum(len(r) for r in sim.tracked) / max(len(sim.tracked), 1)
        print(f"wrote {tel} ({len(sim.t_s)} epochs, {n:.1f} satellites tracked on average, "
              f"loss of lock {sim.loss_of_lock}, seed {sim.seed}) and {truth}")
        return 0
    radius = None if args.shadow_radius_km is None else 1e3 * args.shadow_radius_km
    sim = simulate(case, seed=args.seed, noise_sigma=args.noise, shadow_radius_m=radius, spikes=args.spikes,
                   spike_a=args.spike_size, loss_of_lock=args.loss_of_lock)
    tel, truth = write_simulation(sim, args.out)
    cur = getattr(sim, "currents", sim) if method_of(case).letter == "S+G" else sim
    extra = f", {len(cur.spikes)} spikes of {cur.spike_a} A" if cur.spikes else ""
    if method_of(case).letter == "S+G":
        n = sum(len(r) for r in sim.gnss.tracked) / max(len(sim.gnss.tracked), 1)
        print(f"wrote {tel[0]} ({len(cur.t_s)} samples x {len(cur.columns)} panels, noise {args.noise} A{extra}, "
              f"seed {cur.seed}), {tel[1]} ({len(sim.gnss.t_s)} epochs, {n:.1f} satellites tracked on average, "
              f"loss of lock {sim.gnss.loss_of_lock}, seed {sim.gnss.seed}) and {truth}")
        return 0
    print(f"wrote {tel} ({len(cur.t_s)} samples x {len(cur.columns)} panels, "
          f"noise {args.noise} A{extra}, seed {cur.seed}) and {truth}")
    return 0


class _ProgressLine:
    """One status line on stderr: rewritten in place on a terminal, else
    printed every few seconds."""

    def __init__(self, quiet=False):
        self.quiet = quiet
        self.unit = " A^2"
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, p):
        if self.quiet:
            return
        now = time.monotonic()
        if not self.tty and now - self.last < 5.0 and p.stage == "de":
            return
        if self.tty and now - self.last < 0.1 and p.stage == "de":
            return
        self.last = now
        stage = f"{p.stage} (fallback)" if p.fallback else p.stage
        line = (f"run {p.restart + 1} gen {p.generation:5d}  best J {p.best_J:.6g}{self.unit}  "
                f"{p.evals_per_s:8.0f} evals/s  {p.elapsed_s:6.1f} s  {stage}")
        sys.stderr.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        sys.stderr.flush()

    def done(self):
        if self.tty and not self.quiet:
            sys.stderr.write("\n")


def ambiguity_rows(report):
    """The rows of ``workbench reconstruct``'s table on the solutions that fit as well
    (none without ambiguous partners): a heading with the test, one row per partner."""
    from workbench.fit.ambiguity import HEADLINE

    if not report or not report.get("partners"):
        return []
    rows = [f"{HEADLINE} (Delta chi-square below {report['threshold_delta_chi2']:.2f}, the "
            f"{100 * report['level']:g} % point of chi-square with {report['dof']} degree"
            f"{'' if report['dof'] == 1 else 's'} of freedom):",
            f"  {'partner':<60} {'dchi2':>6} {'angle deg':>9} {'|w| deg/s':>10}  rate differences deg/s"]
    for p in report["partners"]:
        d, w = p["differ"], p["agree"]["omega_norm_deg_s"]
        src = p["source"] if len(p["source"]) <= 60 else p["source"][:57] + "..."
        rows.append(f"  {src:<60} {p['delta_chi2']:>6.2f} {d['attitude_deg']:>9.1f} {w[1]:>10.4f}  "
                    + ", ".join(f"{v:+.4f}" for v in d["rate_difference_deg_s"]))
    return rows


def format_result(result):
    """The parameter table printed by ``workbench reconstruct``."""
    from workbench.methods import method_of_result

    method = method_of_result(result)
    rows = [f"{'parameter':<10} {'value':>14} {'sigma':>12}  unit (case file)"]
    for n, p in result.case.parameters.items():
        unit, f = PARAMETERS[n].unit, PARAMETERS[n].to_si
        v = result.values[n] / f
        sig = "fixed" if p.fixed else f"{result.sigma[n] / f:.4g}"
        rows.append(f"{n:<10} {v:>14.6g} {sig:>12}  {unit}")
    psi, alpha, phi = (math.degrees(a) for a in result.euler)
    w0 = [math.degrees(x) for x in result.omega_B[0]]
    rows.append(f"Euler angles at t0: psi {psi:.3f} deg, alpha {alpha:.3f} deg, phi {phi:.3f} deg")
    rows.append(f"|w| at t0: {math.sqrt(sum(x * x for x in w0)):.4f} deg/s "
                f"(wx {w0[0]:.4f}, wy {w0[1]:.4f}, wz {w0[2]:.4f})")
    if method.letter == "G":
        doc = result.to_json()
        rows.append(f"J = {result.J:.6g} ({doc['J_unit']}) over {result.n_points} "
                    f"{'epochs' if doc['gnss_objective'] == 'axis' else 'satellite-epochs'}; "
                    f"axis residual {doc['axis_residual_rms_deg']:.2f} deg RMS vs the "
                    f"{doc['axis_estimator']} estimates; {100 * doc['misclassified_fraction']:.2f} % "
                    f"of satellite-epochs misclassified")
    elif method.letter == "S+G":
        parts = result.parts
        rows.append(f"J = {result.J:.6g} ({method.J_unit}) over {result.n_points} residual components; "
                    f"currents: reduced chi-square {parts['currents']['chi2_reduced']:.3f}, p = "
                    f"{parts['currents']['noise_floor_p']:.2g}; GNSS axes: reduced chi-square "
                    f"{parts['gnss_axes']['chi2_reduced']:.3f}, p = {parts['gnss_axes']['noise_floor_p']:.2g}")
    else:
        rows.append(f"J = {result.J:.6g} A^2 over {result.n_points} samples; sigma_fit = {result.sigma_fit:.4g} A "
                    f"({100 * result.sigma_rel:.2f} % of Imax); reduced chi-square {result.chi2:.3f}")
    test = describe(result.floor_p, result.floor_dof, result.floor_noise_dof)
    if test:
        rows.append(f"noise-floor test: reduced chi-square {result.chi2:.3f}, {test} "
                    f"(at the floor when p >= {ACCEPT_P:g}): {'reached' if result.floor_reached else 'NOT reached'}")
    rows.append(f"{result.generations} generations, {result.evaluations} evaluations, {result.wall_s:.1f} s")
    if method.letter in ("S", "S+G"):
        rows.append(f"search path: {result.search_path}")
    if len(result.minima) > 1:
        m = result.minima[1]
        unit = f" {method.J_unit}" if method.J_unit else ""
        p = f", p = {m.p:.2g}" if math.isfinite(m.p) else ""
        rows.append(f"runner-up minimum: J = {m.J_raw:.6g}{unit} (reduced chi-square {m.chi2:.2f}{p}), {m.source}")
    rows.extend(ambiguity_rows(result.ambiguities))
    rows.append(result.message)
    return "\n".join(rows)


#: ``reconstruct``'s search options: argument name -> option (each sets the
#: case key of the same name, ``[de]`` or the free tumbler's ``[tumbler]``).
SEARCH_OPTIONS = {"seed": "--seed", "population": "--population", "max_generations": "--max-generations",
                  "restarts": "--restarts", "start": "--start"}


def apply_search_options(case, args, tumbler):
    """Set the search options given on the command line into ``case``.

    Each value is checked against the case keys' own ranges
    (:func:`workbench.io.case.check_de`), so the error names the option.
    ``--restarts N`` counts the runs after the first: the case key counts
    every run, so it becomes N + 1. The free tumbler reads these keys from
    ``[tumbler]`` (its ``seed`` defaulting to ``[de].seed``).
    """
    for key, option in SEARCH_OPTIONS.items():
        given = getattr(args, key)
        if given is None:
            continue
        value = given + 1 if key == "restarts" else given
        if key == "start" and (tumbler or case.method != "solar"):
            raise InputError("only method S has a Sun-vector start: leave the option out", f"{option} {given}")
        if key == "restarts" and given < 0:
            raise InputError(f"must be >= 0 (the DE runs after the first), got {given}", f"{option} {given}")
        if key == "restarts" and given > 0 and not tumbler and case.de.strategy == "published":
            raise InputError("[de].strategy \"published\" makes one DE run: give 0 or use strategy "
                             "\"robust\"", f"{option} {given}")
        try:
            check_de(dataclasses.replace(case.de, **{key: value}))
        except InputError as e:
            raise InputError(e.message, f"{option} {given}") from None
        if tumbler:
            case.tumbler[key] = value
        else:
            setattr(case.de, key, value)


def cmd_export(args):
    import json

    from workbench.methods.export import write_result_aem

    check_output(args.aem, f"--aem {args.aem}")
    if args.result.is_dir():
        raise InputError("is a folder: give a result JSON", str(args.result))
    if not args.result.is_file():
        raise InputError("file not found", str(args.result))
    try:
        doc = json.loads(args.result.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror or e})", str(args.result)) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        where = f"line {e.lineno}" if isinstance(e, json.JSONDecodeError) else None
        raise InputError(f"not a result JSON ({e.msg if isinstance(e, json.JSONDecodeError) else e.reason})",
                         str(args.result), where) from None
    try:
        write_result_aem(doc, args.aem, frame=args.frame, source=str(args.result))
    except InputError:
        raise
    except (AttributeError, TypeError, ValueError, KeyError) as e:
        # a hand-edited or foreign document with a value of the wrong type somewhere
        raise InputError(f"not a result JSON of the workbench ({type(e).__name__}: {e})",
                         str(args.result)) from None
    print(f"wrote {args.aem}")
    return 0


def cmd_reconstruct(args):
    # bad paths are refused before the case is read and the fit started
    for given, option in ((args.out, "--out"), (args.report, "--report"), (args.history, "--history"),
                           (args.aem, "--aem")):
        if given is not None:
            check_output(given, f"{option} {given}")
    if args.telemetry is not None:
        check_input_file(args.telemetry, "--telemetry")
    from workbench.fit.results import attitude_history_csv
    from workbench.methods import method_of, reconstruct
    from workbench.viz.figures import write_report

    path = case_path(args.case)
    case = load_case(path)
    if args.telemetry is not None:
        case.telemetry_file = args.telemetry
    method = method_of(case)
    apply_search_options(case, args, tumbler=method.attitude_frame == "inertial-sun")
    if args.out is not None:
        out = args.out
    elif path != Path(args.case):       # a sample by its name: never write into the bundled data
        out = Path(f"{args.case}-result.json")
    else:
        out = case.base_dir / "result.json"
    if args.out is None:
        check_output(out, f"{out} (the default of --out)")
    cancel = threading.Event()

    def on_sigint(signum, frame):
        if cancel.is_set():
            raise KeyboardInterrupt
        cancel.set()
        sys.stderr.write("\nstopping: finishing with the best solution so far (Ctrl-C again to abort)\n")

    old = signal.signal(signal.SIGINT, on_sigint)
    progress = _ProgressLine(args.quiet)
    progress.unit = f" {method.J_unit}" if method.J_unit else ""
    try:
        result = reconstruct(case, on_generation=progress, cancel=cancel)
    finally:
        signal.signal(signal.SIGINT, old)
        progress.done()
    write_json_atomic(out, result.to_json())
    print(format_result(result))
    print(f"wrote {out}")
    if args.history:
        write_text_atomic(args.history, attitude_history_csv(result))
        print(f"wrote {args.history}")
    if args.report:
        write_report(result, args.report)
        print(f"wrote {args.report}")
    if args.aem is not None:
        from workbench.methods.export import write_result_aem
        write_result_aem(result.to_json(), args.aem)
        print(f"wrote {args.aem}")
    # interrupted by Ctrl-C: the best result so far is written, the status says so
    if result.cancelled:
        return 130
    if not result.floor_reached:
        sys.stderr.write(f"workbench: the fit did not reach the noise floor (exit status {EXIT_ABOVE_FLOOR}); "
                         f"the result is in {out}\n")
        return EXIT_ABOVE_FLOOR
    return 0


# --------------------------------------------------------------------------
# Monte Carlo campaigns (workbench.campaign)

def _add_campaign_commands(sub):
    m = sub.add_parser("montecarlo", help="a Monte Carlo campaign (simulate + fit N random initial states) on Dask",
                       epilog=example("workbench montecarlo data/aist-like/montecarlo.toml --runs 4 "
                                      "--out out/mc.parquet"))
    m.add_argument("case", type=Path, help=CASE_HELP)
    m.add_argument("--runs", type=int, required=True, help="number of runs (random initial states)")
    m.add_argument("--variants", nargs="+", default=None,
                   help="model variants to fit (method S: albedo, no-albedo, view-factor, and published, "
                        "published-polish, published-fixed, published-collapse; default albedo no-albedo; "
                        "method G: axis-noise, cone, lsq, and axis-noise-published[-collapse[-free]])")
    m.add_argument("--scheduler", default=None, help="address of a Dask scheduler (default: a local cluster)")
    m.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    m.add_argument("--seed", type=int, default=None, help="campaign seed (default: [de].seed)")
    m.add_argument("--noise", type=float, default=0.0,
                   help="simulated current noise sigma, A (default 0, as published)")
    m.add_argument("--dashboard", default="127.0.0.1:8787", help="dashboard address of the local cluster")
    m.add_argument("--out", type=Path, required=True, help="results (Parquet); an existing file is resumed")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=cmd_montecarlo)

    r = sub.add_parser("report", help="histograms and tables of a campaign's Parquet file",
                       epilog=example("workbench report out/mc.parquet --out out/mc-report"))
    r.add_argument("results", type=Path)
    r.add_argument("--out", type=Path, default=None, help="output folder (default: FILE_report beside the file)")
    r.set_defaults(func=cmd_report)

    v = sub.add_parser("serve", help="serve the app (the page workbench.app builds) with the memory settings "
                                     "of a long-running server",
                       usage="workbench serve [--address A] [--port P] "
                             "[--allow-websocket-origin HOST:PORT] [-- PANEL-SERVE-OPTIONS]",
                       epilog="Options after -- go to panel serve unchanged.\n\n"
                              + example("workbench serve --port 8080 -- --show"))
    v.add_argument("--address", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; 0.0.0.0 for every interface, "
                        "with --allow-websocket-origin)")
    v.add_argument("--port", type=int, default=5006, help="port (default 5006)")
    v.add_argument("--allow-websocket-origin", dest="origins", action="append", default=[],
                   metavar="HOST:PORT", help="a further origin the browser may connect from (repeatable)")
    v.set_defaults(func=cmd_serve, panel_args=[])


def cmd_montecarlo(args):
    from workbench.campaign import run_campaign

    if args.runs < 1:
        raise InputError(f"must be >= 1, got {args.runs}", "--runs")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"must be >= 1, got {args.workers}", "--workers")
    if not (args.noise >= 0 and math.isfinite(args.noise)):
        raise InputError(f"must be a finite number >= 0, got {args.noise}", "--noise")
    check_output(args.out, f"--out {args.out}")
    case = load_case(case_path(args.case))
    # SIGINT / SIGTERM stop the campaign cleanly: the runs in flight are
    # abandoned, the finished rows are already in the file (each written
    # atomically), the cluster is closed; a second signal aborts at once
    cancel = threading.Event()
    caught = []

    def stop(signum, frame):
        if caught:
            raise KeyboardInterrupt
        caught.append(signum)
        cancel.set()

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        df = run_campaign(case, args.runs, args.out, variants=args.variants, seed=args.seed,
                          noise_sigma=args.noise, scheduler=args.scheduler, n_workers=args.workers,
                          progress=not args.quiet, dashboard_address=args.dashboard, cancel=cancel)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    n = df["run"].nunique() if len(df) else 0
    if caught:
        name = signal.Signals(caught[0]).name
        sys.stderr.write(f"workbench: {name}: campaign stopped, {n} finished runs kept in {args.out}; "
                         "rerun the same command to resume\n")
        return 128 + caught[0]
    print(f"wrote {args.out} ({n} runs, {len(df)} rows); `workbench report {args.out}` makes the report")
    return 0


def cmd_report(args):
    if args.out is not None:
        check_output(args.out, f"--out {args.out}", folder=True)
    from workbench.campaign import format_bounds, format_comparison
    from workbench.viz.figures import campaign_report

    rep = campaign_report(args.results, args.out)
    print(format_comparison(rep["comparison"]))
    if rep["bounds"] is not None:
        print(format_bounds(rep["bounds"]))
    for f in rep["files"]:
        print(f"wrote {f}")
    return 0


def cmd_serve(args):
    from workbench.app.serving import WILDCARD_ADDRESSES, server_command, server_environment

    if not 0 < args.port < 65536:
        raise InputError(f"must be a port number 1-65535, got {args.port}", "--port")
    app = Path(__file__).resolve().parent / "app" / "recon.py"     # ships in the package
    if args.address in WILDCARD_ADDRESSES and not args.origins:
        raise InputError("binds every interface: name the HOST:PORT browsers will use with "
                         "--allow-websocket-origin", "--address")
    for option in (a.split("=", 1)[0] for a in args.panel_args):
        if option in ("--address", "--port", "--allow-websocket-origin"):
            raise InputError(f"give {option} to workbench serve itself, before --", "panel serve options")
    cmd = server_command(app, args.address, args.port, args.origins, args.panel_args)
    # exec: the server is this process (signals, exit status and pid are panel's),
    # and the allocator settings are in place before its interpreter starts
    try:
        os.execve(sys.executable, cmd, server_environment())  # noqa: S606 - our own panel serve command
    except OSError as e:
        raise InputError(f"could not start {sys.executable}: {e.strerror or e}", "serve") from None


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    passthrough = []
    if argv[:1] == ["serve"] and "--" in argv:      # what follows -- is panel serve's
        i = argv.index("--")
        argv, passthrough = argv[:i], argv[i + 1:]
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        hint = " (options for panel serve go after --)" if args.command == "serve" else ""
        parser.error(f"unrecognized arguments: {' '.join(unknown)}{hint}")
    if args.command is None:
        # `workbench` alone: its usage and the list of commands, as argparse
        # does for a missing argument (stderr, exit status 2)
        parser.print_help(sys.stderr)
        return 2
    if args.command == "serve":
        args.panel_args = passthrough
    try:
        return args.func(args)
    except InputError as e:
        sys.stderr.write(f"workbench: error: {e}\n")
        return 2
    except OSError as e:
        # a folder that does not exist or is not writable: a user mistake
        sys.stderr.write(f"workbench: error: cannot write {e.filename or ''} ({e.strerror or e})\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("workbench: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
