"""The ``kernsyn`` command line: demonstrations, fitting, adaptation, Table II, figures, and
``reproduce``, which runs them all and writes a results folder with an ``index.md``.

Every step writes files and says where; fitted models travel as ``state_dict`` files
(:mod:`experiments.model_io`). ``--small`` runs a reduced configuration (seconds, for tests
and a first look).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import torch

__all__ = ["main", "build_parser", "DEFAULT_HANDS"]

DEFAULT_HANDS = ("barrett", "dexmart")
_OBJECTS = ("cube", "sphere", "cylinder")


# ----------------------------------------------------------------------------- configuration
def _demo_options(small: bool) -> dict:
    if small:
        return {"repeats": 1, "n_steps": 40, "primitives": ("grasp", "rotation"),
                "grasp_options": {"n_samples": 256, "n_candidates": 8}, "on_failure": "skip"}
    return {"repeats": 2, "n_steps": 60, "primitives": ("grasp", "rotation", "translation"), "on_failure": "skip"}


def _fit_options(small: bool) -> dict:
    return {"n_components": 4 if small else 6, "n_reference": 30 if small else 50}


def _refine_steps(small: bool) -> int:
    return 4 if small else 15


def _hand(name: str):
    from hand_models.hand import load_hand

    return load_hand(name)


def _progress(it, desc: str, quiet: bool):
    from tqdm.auto import tqdm

    return tqdm(it, desc=desc, disable=quiet, leave=False, file=sys.stderr)


def _say(msg: str, quiet: bool = False) -> None:
    if not quiet:
        print(msg, flush=True)


# ----------------------------------------------------------------------------- steps
def _training_objects(shapes: Sequence[str] | None, sizes: Sequence[float] | None):
    if not shapes and not sizes:
        return None
    if not sizes:
        raise ValueError("--shapes needs --sizes (object widths, m)")
    shapes = list(shapes or _OBJECTS)
    for sh in shapes:
        if sh not in _OBJECTS:
            raise ValueError(f"unknown object shape {sh!r}; choose from {list(_OBJECTS)}")
    return [(sh, float(w)) for sh in shapes for w in sizes]


def run_demos(hand_name: str, out: Path, *, small: bool, seed: int, quiet: bool,
              shapes: Sequence[str] | None = None, sizes: Sequence[float] | None = None,
              primitives: Sequence[str] | None = None) -> Path:
    """Synthesise demonstrations for a hand and write ``demos_<hand>.pt``."""
    from .demonstrations import synthesize_demonstrations

    hand = _hand(hand_name)
    opts = _demo_options(small)
    if primitives is not None:
        opts["primitives"] = tuple(primitives)
    demos = synthesize_demonstrations(hand, _training_objects(shapes, sizes), seed=seed,
                                      progress=not quiet, **opts)
    path = demos.save(out / f"demos_{hand_name}.pt")
    _say(f"demos: {len(demos)} demonstrations of hand {hand_name!r} -> {path}", quiet)
    return Path(path)


def run_fit(hand_name: str, demos_path: Path, out: Path, *, small: bool, quiet: bool) -> Path:
    """Fit the pipeline of a hand on its demonstrations and write ``model_<hand>.pt``."""
    from .demonstrations import DemonstrationSet
    from .model_io import save_pipeline
    from .pipeline import SynergyGraspPipeline

    demos = DemonstrationSet.load(demos_path)
    hand = _hand(hand_name)
    pipe = SynergyGraspPipeline.fit(hand, demos, **_fit_options(small))
    path = save_pipeline(pipe, out / f"model_{hand_name}.pt")
    ratio = pipe.model.synergies.explained_variance_ratio
    _say(f"fit: hand {hand_name!r}, {pipe.model.n_synergies} synergies "
         f"({100 * float(ratio.sum()):.1f} % of the variance) -> {path}", quiet)
    return path


def _object_from_args(name: str, size: float | None, height: float | None):
    from .table2 import TABLE2_OBJECTS, make_table2_object

    if name not in _OBJECTS:
        raise ValueError(f"unknown object {name!r}; choose one of {list(_OBJECTS)}")
    spec = dict(TABLE2_OBJECTS[name])
    if size is not None:
        spec["size" if name == "cube" else "radius"] = size
    if height is not None:
        if name != "cylinder":
            raise ValueError("--height applies to a cylinder only")
        spec["height"] = height
    return make_table2_object(name, spec), spec


def run_adapt(model_path: Path, obj_name: str, out: Path, *, size=None, height=None,
              grasp_type: str = "auto", small: bool = False, quiet: bool = False) -> Path:
    """Adapt a fitted model to an object; write the joint trajectory and the grasp report."""
    from .model_io import load_pipeline

    pipe = load_pipeline(model_path)
    obj, spec = _object_from_args(obj_name, size, height)
    t0 = time.perf_counter()
    r = pipe.adapt(obj, grasp_type, refine_steps=_refine_steps(small))
    seconds = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    stem = f"adapted_{pipe.hand.name}_{obj_name}"
    torch.save({"t": r.t, "q": r.q, "e_grasp": r.e_grasp, "joint_names": pipe.hand.joint_names,
                "object": obj_name, "object_spec": spec,
                "object_position": r.object.position}, out / f"{stem}.pt")
    report = {"hand": pipe.hand.name, "object": obj_name, "object_spec": spec,
              "seconds": seconds, "timings": r.timings, **r.analysis.as_row(),
              "candidates": {k: v.force_closure_cost for k, v in r.candidates.items()},
              "cost_history": r.refinement.cost}
    (out / f"{stem}.json").write_text(json.dumps(report, indent=2, default=float))
    _say(f"adapt: {pipe.hand.name} / {obj_name}: {r.grasp_type}, force-closure index "
         f"{r.analysis_before.force_closure_cost:.4g} -> {r.analysis.force_closure_cost:.4g} "
         f"(Eq. 44), {seconds:.2f} s -> {out / stem}.pt/.json", quiet)
    return out / f"{stem}.json"


def run_table2(model_paths: dict[str, Path], out: Path, *, small: bool, quiet: bool,
               objects: Sequence[str] | None = None):
    """Table II for the given fitted models; writes table2.md and table2.csv."""
    from .model_io import load_pipeline
    from .table2 import TABLE2_OBJECTS, table2_rows, write_table2

    names = list(objects or _OBJECTS)
    for o in names:
        if o not in TABLE2_OBJECTS:
            raise ValueError(f"unknown object {o!r}; choose from {list(TABLE2_OBJECTS)}")
    pipes = {h: load_pipeline(p) for h, p in model_paths.items()}
    bar = _progress(range(len(pipes) * len(names)), "table2", quiet)
    rows, grasps = table2_rows(pipes, {o: TABLE2_OBJECTS[o] for o in names},
                               refine_steps=_refine_steps(small),
                               progress=lambda s: bar.update(1) if hasattr(bar, "update") else None)
    bar.close()
    csv_path, md_path = write_table2(rows, out)
    _say(f"table2: {len(rows)} rows -> {md_path}, {csv_path}", quiet)
    return rows, grasps, md_path, csv_path


def run_figures(model_paths: dict[str, Path], demos_paths: dict[str, Path], out: Path, *,
                grasps=None, small: bool, quiet: bool, objects: Sequence[str] | None = None
                ) -> dict[str, Path]:
    """The kernelized-synergy profile, explained variance, the INSPIRE synergy postures and
    snapshots of the final grasps."""
    from . import figures
    from .demonstrations import DemonstrationSet
    from .model_io import load_pipeline

    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    hand_name = "dexmart" if "dexmart" in model_paths else next(iter(model_paths))
    pipe = load_pipeline(model_paths[hand_name])
    demos = DemonstrationSet.load(demos_paths[hand_name])
    adapted = []
    for obj_name in list(objects or _OBJECTS):
        if grasps is not None and (hand_name, obj_name) in grasps:
            r = grasps[(hand_name, obj_name)]
        else:
            obj, _ = _object_from_args(obj_name, None, None)
            r = pipe.adapt(obj, "auto", refine_steps=_refine_steps(small))
        adapted.append((obj_name, r.model, torch.tensor([pipe.grasp_time, pipe.time_span[1]]),
                        torch.stack([r.e_grasp, r.e_grasp])))
    try:
        path = out / f"synergy_profile_{hand_name}.png"
        figures.synergy_profile_figure(pipe.model, [d.q for d in demos], [d.t for d in demos],
                                       adapted=adapted, path=path)
        written["profile"] = path
    except ValueError as err:  # e.g. a one-synergy model has no (e1, e2) plane
        _say(f"figures: no synergy profile for {hand_name}: {err}", quiet)
    written["variance"] = out / f"explained_variance_{hand_name}.png"
    figures.explained_variance_figure(pipe.model.synergies, path=written["variance"])
    # The INSPIRE hand's synergy subspace (from its own grasp demonstrations).
    if "inspire" in model_paths:
        ins = load_pipeline(model_paths["inspire"])
        try:
            path = out / "synergies_inspire.png"
            figures.synergy_postures_figure(ins.hand, ins.model.synergies, path=path)
            written["inspire"] = path
        except ValueError as err:
            _say(f"figures: no INSPIRE synergy figure: {err}", quiet)
    if grasps is not None:
        hands = {hand_name: pipe.hand}
        for (h, o), r in _progress(list(grasps.items()), "snapshots", quiet):
            if h not in hands:
                hands[h] = _hand(h)
            p = out / f"grasp_{h}_{o}.png"
            figures.grasp_snapshot(hands[h], r.q[-1], r.object, path=p)
            written[f"grasp_{h}_{o}"] = p
    _say(f"figures: {len(written)} images -> {out}", quiet)
    return written


#: The paper's task scenes: name -> (module in experiments.scenes, function).
PAPER_TASKS = {"pour": ("task_pour", "pouring_task"), "jar": ("task_jar", "jar_task"),
               "latch": ("task_latch", "latch_task"),
               "priority": ("task_priority", "priority_task"),
               "carrom": ("task_carrom", "carrom_task")}
_GRASP_SCENES = ("hold", "rotate", "translate")


def _paper_task(name: str):
    import importlib

    module, func = PAPER_TASKS[name]
    try:
        mod = importlib.import_module(f"experiments.scenes.{module}")
    except ImportError as err:
        raise ValueError(f"task {name!r} is not available in this installation: {err}") from None
    return getattr(mod, func)


def run_scene(hand_name: str, obj_name: str, task: str, out: Path, *, seed: int = 0,
              grasp_type: str = "tripodal", quiet: bool = False, gui: bool = False) -> Path:
    """Run a PyBullet scene — a grasp scene (hold, rotate, translate an object) or one of the
    paper's tasks (pour, jar, latch, priority, carrom; ``obj_name`` is then unused) — and
    write snapshots, a GIF and the measured criteria as JSON."""
    from .scenes import run_grasp_scene

    if task not in _GRASP_SCENES and task not in PAPER_TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of "
                         f"{list(_GRASP_SCENES) + list(PAPER_TASKS)}")
    out.mkdir(parents=True, exist_ok=True)
    stem = (f"scene_{hand_name}_{obj_name}_{task}" if task in _GRASP_SCENES
            else f"task_{hand_name}_{task}")
    t0 = time.perf_counter()
    if gui and task not in _GRASP_SCENES:
        raise ValueError(f"--gui is available for the grasp scenes {list(_GRASP_SCENES)}, "
                         f"not for task {task!r}")
    if task in _GRASP_SCENES:
        result = run_grasp_scene(_hand(hand_name), obj_name, task, grasp_type=grasp_type,
                                 seed=seed, snapshots=out / stem, gif=out / f"{stem}.gif",
                                 scene_kw={"gui": True} if gui else None)
        summary = result.summary()
    else:
        outcome = _paper_task(task)(hand_name, snapshots=out / stem, gif=out / f"{stem}.gif")
        summary = {"task": task, "success": bool(outcome.success),
                   "criteria": outcome.criteria,
                   "thresholds": {k: list(v) if isinstance(v, tuple) else v
                                  for k, v in outcome.thresholds.items()},
                   **outcome.result.summary()}
    summary["wall_seconds"] = time.perf_counter() - t0
    path = out / f"{stem}.json"
    path.write_text(json.dumps(summary, indent=2, default=str))
    verdict = (f"success {summary['success']}" if "success" in summary
               else f"dropped {summary.get('drop_dropped')}")
    what = f"{obj_name} / {task}" if task in _GRASP_SCENES else f"task {task}"
    _say(f"scene: {hand_name} / {what}: grasp {summary.get('grasp_type')}, "
         f"{verdict}, {summary['wall_seconds']:.1f} s -> {path}", quiet)
    return path


def _files_cell(rel: Path) -> str:
    """Markdown links to a scene's JSON summary and its GIF."""
    return f"[json]({rel}), [gif]({rel.with_suffix('.gif')})"


def _fmt_value(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def run_reproduce(out: Path, *, hands: Sequence[str], small: bool, seed: int, quiet: bool,
                  shapes: Sequence[str] | None = None, sizes: Sequence[float] | None = None,
                  objects: Sequence[str] | None = None) -> Path:
    """The whole chain; writes ``index.md`` linking the table and the images."""
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    all_hands = list(hands) + (["inspire"] if "inspire" not in hands else [])
    demos_paths, model_paths = {}, {}
    for h in _progress(all_hands, "demonstrations", quiet):
        t0 = time.perf_counter()
        # The INSPIRE hand only shows its synergy subspace: its grasps suffice.
        demos_paths[h] = run_demos(h, out, small=small, seed=seed, quiet=quiet, shapes=shapes,
                                   sizes=sizes, primitives=("grasp",) if h == "inspire" else None)
        timings[f"demos {h}"] = time.perf_counter() - t0
    for h in _progress(all_hands, "fitting", quiet):
        t0 = time.perf_counter()
        model_paths[h] = run_fit(h, demos_paths[h], out, small=small, quiet=quiet)
        timings[f"fit {h}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    table_models = {h: model_paths[h] for h in hands}
    rows, grasps, md_path, csv_path = run_table2(table_models, out, small=small, quiet=quiet,
                                                 objects=objects)
    timings["adaptation + analysis (table2)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    images = run_figures(model_paths, demos_paths, out / "figures", grasps=grasps, small=small,
                         quiet=quiet, objects=objects)
    timings["figures"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene_jobs = [("dexmart", "sphere", "hold")] if small else [
        ("dexmart", "sphere", "hold"), ("dexmart", "sphere", "rotate"),
        ("barrett", "sphere", "hold")]
    scene_rows = []
    for h, o, task in _progress(scene_jobs, "scenes", quiet):
        try:
            p = run_scene(h, o, task, out / "scenes", seed=seed, quiet=quiet)
            scene_rows.append((h, o, task, json.loads(p.read_text()), p))
        except ValueError as err:  # a scene that cannot be planned is reported, not fatal
            scene_rows.append((h, o, task, {"error": str(err)}, None))
    # The pipeline's own adapted grasps (Table II), executed in PyBullet.
    from .scenes.adapted import run_adapted_scene

    executed, loaded = [], {}
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    for (h, o), r in _progress(list(grasps.items())[: 1 if small else None], "executing",
                               quiet):
        stem = out / "scenes" / f"adapted_{h}_{o}"
        if h not in loaded:
            loaded[h] = _hand(h)
        try:
            res = run_adapted_scene(loaded[h], r, seed=seed, snapshots=stem,
                                    gif=stem.with_suffix(".gif"))
            summ = res.summary()
            summ["approach"] = res.info["approach"]
            stem.with_suffix(".json").write_text(json.dumps(summ, indent=2, default=str))
            executed.append((h, o, summ, stem.with_suffix(".json")))
        except ValueError as err:
            executed.append((h, o, {"error": str(err)}, None))
    task_rows = []
    for task in _progress([] if small else list(PAPER_TASKS), "paper tasks", quiet):
        try:
            p = run_scene("dexmart", "-", task, out / "scenes", seed=seed, quiet=quiet)
            task_rows.append((task, json.loads(p.read_text()), p))
        except ValueError as err:
            task_rows.append((task, {"error": str(err)}, None))
    timings["scenes"] = time.perf_counter() - t0
    adapt_times = sorted(r.adapt_seconds for r in rows)
    total = time.perf_counter() - t_start
    lines = ["# kernsyn results", "",
             f"Hands {', '.join(hands)} (and inspire for its synergy figure); "
             f"{'small' if small else 'full'} configuration, seed {seed}; "
             f"total {total:.1f} s on this machine.", "",
             f"- [Table II (Markdown)]({md_path.name}) and [CSV]({csv_path.name})"]
    lines += [f"- [{k}]({p.relative_to(out)})" for k, p in images.items()]
    lines += ["", "## Table II", "", md_path.read_text().split("\n", 2)[2], "",
              "## PyBullet scenes", "",
              "Real-time factors: simulated seconds per second of the stepping loop, by wall "
              "clock and by this process's CPU time (the fair figure on a shared machine).", "",
              "| hand | object | task | grasp type | dropped | max displacement mm | "
              "real-time factor (wall / cpu) | files |", "|---|---|---|---|---|---|---|---|"]
    for h, o, task, summ, p in scene_rows:
        if p is None:
            lines.append(f"| {h} | {o} | {task} | error: {summ['error']} | | | | |")
            continue
        rel = p.relative_to(out)
        lines.append(f"| {h} | {o} | {task} | {summ.get('grasp_type')} | "
                     f"{summ.get('drop_dropped')} | {1000 * summ.get('displacement_max', 0):.2f} | "
                     f"{summ.get('real_time_factor', 0):.1f} / "
                     f"{summ.get('real_time_factor_cpu', 0):.1f} | {_files_cell(rel)} |")
    if executed:
        lines += ["", "### Table II grasps executed in PyBullet", "",
                  "The adapted joint trajectories, a 2 mm squeeze, then a 2 s hold under "
                  "gravity once the support fades.", "",
                  "| hand | object | approach | fingers in contact | dropped | max displacement "
                  "mm | files |", "|---|---|---|---|---|---|---|"]
        for h, o, summ, p in executed:
            if p is None:
                lines.append(f"| {h} | {o} | error: {summ['error']} | | | | |")
                continue
            rel = p.relative_to(out)
            lines.append(f"| {h} | {o} | {summ['approach']} | "
                         f"{'+'.join(summ.get('fingers_in_contact', [])) or '-'} | "
                         f"{summ.get('drop_dropped')} | "
                         f"{1000 * summ.get('displacement_max', 0):.1f} | {_files_cell(rel)} |")
    if task_rows:
        lines += ["", "### The paper's tasks (Dexmart)", "",
                  "| task | success | measured criteria | files |", "|---|---|---|---|"]
        for task, summ, p in task_rows:
            if p is None:
                lines.append(f"| {task} | - | {summ['error']} | |")
                continue
            crit = ", ".join(f"{k} = {_fmt_value(v)}" for k, v in summ["criteria"].items())
            rel = p.relative_to(out)
            lines.append(f"| {task} | {summ['success']} | {crit} | {_files_cell(rel)} |")
    lines += ["", "## Timings (s)", ""]
    lines += [f"- {k}: {v:.2f}" for k, v in timings.items()]
    if adapt_times:
        med = adapt_times[len(adapt_times) // 2]
        lines.append(f"- adaptation per object incl. Eq. 44 and analysis, median: {med:.3f}")
    lines.append("")
    index = out / "index.md"
    index.write_text("\n".join(lines))
    _say(f"reproduce: done in {total:.1f} s -> {index}", quiet)
    return index


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kernsyn", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, out_default="results"):
        sp.add_argument("--out", type=Path, default=Path(out_default), help="output folder")
        sp.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (default 1: the pipeline's tensors are "
                             "small, and a thread pool costs more than it gains)")
        sp.add_argument("--small", action="store_true", help="a reduced, fast configuration")
        sp.add_argument("--quiet", action="store_true", help="no progress bars or messages")

    def training(sp):
        sp.add_argument("--shapes", nargs="+", help=f"training shapes ({', '.join(_OBJECTS)})")
        sp.add_argument("--sizes", nargs="+", type=float,
                        help="training object widths, m (default: fractions of the hand's reach)")

    def table_objects(sp):
        sp.add_argument("--objects", nargs="+", choices=list(_OBJECTS),
                        help="Table II objects (default: all three)")

    sp = sub.add_parser("reproduce", help="run the whole chain and write index.md")
    common(sp)
    sp.add_argument("--hands", nargs="+", default=list(DEFAULT_HANDS))
    sp.add_argument("--seed", type=int, default=0)
    training(sp)
    table_objects(sp)

    sp = sub.add_parser("demos", help="synthesise demonstrations for a hand")
    common(sp)
    sp.add_argument("--hand", required=True)
    sp.add_argument("--seed", type=int, default=0)
    training(sp)

    sp = sub.add_parser("fit", help="fit the kernelized-synergy pipeline on demonstrations")
    common(sp)
    sp.add_argument("--hand", required=True)
    sp.add_argument("--demos", type=Path, required=True, help="a file written by `demos`")

    sp = sub.add_parser("adapt", help="adapt a fitted model to a new object")
    common(sp)
    sp.add_argument("--model", type=Path, required=True, help="a file written by `fit`")
    sp.add_argument("--object", required=True, help=f"one of {', '.join(_OBJECTS)}")
    sp.add_argument("--size", type=float, help="cube edge or sphere/cylinder radius, m")
    sp.add_argument("--height", type=float, help="cylinder height, m")
    sp.add_argument("--grasp-type", default="auto",
                    choices=["auto", "bipodal", "tripodal", "quadpodal"])

    sp = sub.add_parser("table2", help="the paper's Table II from fitted models")
    common(sp)
    sp.add_argument("--models", type=Path, nargs="+", required=True,
                    help="files written by `fit` (one per hand)")
    table_objects(sp)

    sp = sub.add_parser("scene", help="run a PyBullet task scene (DIRECT mode)")
    common(sp)
    sp.add_argument("--hand", required=True)
    sp.add_argument("--object", default="sphere", help=f"one of {', '.join(_OBJECTS)}")
    sp.add_argument("--task", default="hold",
                    choices=list(_GRASP_SCENES) + list(PAPER_TASKS),
                    help="a grasp scene on --object, or one of the paper's tasks")
    sp.add_argument("--grasp-type", default="tripodal",
                    choices=["bipodal", "tripodal", "quadpodal"])
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--gui", action="store_true",
                    help="show the scene in PyBullet's GUI (needs a display)")

    sp = sub.add_parser("figures", help="the kernelized-synergy figures")
    common(sp)
    sp.add_argument("--models", type=Path, nargs="+", required=True)
    sp.add_argument("--demos", type=Path, nargs="+", required=True)
    table_objects(sp)
    return p


def _by_hand(paths: Sequence[Path], kind: str) -> dict[str, Path]:
    out = {}
    for p in paths:
        stem = Path(p).stem
        prefix = f"{kind}_"
        if not stem.startswith(prefix):
            raise ValueError(f"{p}: expected a file named {kind}_<hand>.pt")
        out[stem[len(prefix):]] = Path(p)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(max(1, args.threads))
    try:
        if args.command == "reproduce":
            run_reproduce(args.out, hands=args.hands, small=args.small, seed=args.seed,
                          quiet=args.quiet, shapes=args.shapes, sizes=args.sizes,
                          objects=args.objects)
        elif args.command == "demos":
            args.out.mkdir(parents=True, exist_ok=True)
            run_demos(args.hand, args.out, small=args.small, seed=args.seed, quiet=args.quiet,
                      shapes=args.shapes, sizes=args.sizes)
        elif args.command == "fit":
            run_fit(args.hand, args.demos, args.out, small=args.small, quiet=args.quiet)
        elif args.command == "adapt":
            run_adapt(args.model, args.object, args.out, size=args.size, height=args.height,
                      grasp_type=args.grasp_type, small=args.small, quiet=args.quiet)
        elif args.command == "table2":
            run_table2(_by_hand(args.models, "model"), args.out, small=args.small,
                       quiet=args.quiet, objects=args.objects)
        elif args.command == "scene":
            run_scene(args.hand, args.object, args.task, args.out, seed=args.seed,
                      grasp_type=args.grasp_type, quiet=args.quiet, gui=args.gui)
        elif args.command == "figures":
            run_figures(_by_hand(args.models, "model"), _by_hand(args.demos, "demos"),
                        args.out, small=args.small, quiet=args.quiet, objects=args.objects)
    except (ValueError, FileNotFoundError) as err:
        print(f"kernsyn {args.command}: error: {err}", file=sys.stderr)
        return 2
    finally:
        torch.set_num_threads(old_threads)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
