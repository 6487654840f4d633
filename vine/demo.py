"""`vine demo OUTDIR`: the whole pipeline on a small synthetic set, ending in a report.

Every stage runs a real `vine` command in-process, so the command shown in the report is
exactly the one that produced its numbers and figures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from vinedata.errors import VineError

from vine.report import Report, Section, Table

# The shipped UNet, by name: training.shipped finds it inside the installed package.
DEFAULT_CKPT = "unet-synth"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vine demo", description=__doc__.splitlines()[0],
                                allow_abbrev=False)
    p.add_argument("outdir", help="folder for the data, derived files, figures and report")
    p.add_argument("--scans", type=int, default=12, help="synthetic scans (default 12)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--preset", default="small", choices=["test", "small", "full"])
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--segmentation", default="checkpoint", choices=["checkpoint", "train", "truth"],
                   help="where cane masks come from: the shipped UNet checkpoint (default), a "
                        "quick UNet trained first, or the synthetic true labels")
    p.add_argument("--ckpt", default=DEFAULT_CKPT,
                   help=f"segmentation checkpoint: a file, or a shipped one by name "
                        f"(default {DEFAULT_CKPT})")
    p.add_argument("--folds", type=int, default=100, help="random 70/30 splits for vigor")
    p.add_argument("--vigor-scans", type=int, default=40,
                   help="vines of the separate, cheap vigor set (preset test) on which the "
                        "learned predictors meet the linear model (0: skip; default 40)")
    p.add_argument("--vigor-folds", type=int, default=3,
                   help="random 70/30 splits of the vigor set, one fit per model each "
                        "(default 3)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing demo folder's files")
    p.add_argument("--json", action="store_true",
                   help="print the report's stages, tables and files as JSON (the stages' own "
                        "output goes to stderr)")
    return p


class Runner:
    """Runs `vine` commands in-process, timing each, capturing --json output."""

    def __init__(self, report: Report, quiet_stdout: bool = False):
        self.report = report
        self.quiet_stdout = quiet_stdout  # --json: what the stages print goes to stderr

    def __call__(self, title: str, argv: Sequence[str], *, parse_json: bool = False,
                 section: Section | None = None) -> tuple[Section, Any]:
        from vine.cli import main

        cmd = "vine " + " ".join(shlex.quote(str(a)) for a in argv)
        sys.stderr.write(f"\n== {title}\n$ {cmd}\n")
        out = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(out if parse_json else sys.stderr) \
                if parse_json or self.quiet_stdout else contextlib.nullcontext():
            rc = main([str(a) for a in argv])
        dt = time.perf_counter() - t0
        if rc != 0:
            raise VineError(f"demo stage {title!r} failed (exit {rc}): {cmd}")
        sec = section or self.report.section(title)
        sec.command = (sec.command + "\n" if sec.command else "") + cmd
        sec.seconds = (sec.seconds or 0.0) + dt
        data = json.loads(out.getvalue()) if parse_json else None
        return sec, data


def _vigor_set(run: "Runner", args, out: Path, ow: list, mask_args: list,
               ckpt: str | None) -> None:
    """Stage 6b: a separate cheap set (preset test) through the realistic path to a
    pruning-weight export, and the learned predictors beside the linear model on it."""
    title = "6b. Pruning weight: learned predictors on a vigor set"
    vd = out / "vigor_set"
    vd.mkdir(parents=True, exist_ok=True)
    f = {k: vd / f"{k}.h5" for k in ("synth", "masks", "clouds", "skeletons", "export")}
    sec, _ = run(title, ["data", "synth", f["synth"], "--scans", args.vigor_scans, "--seed",
                         args.seed + 1, "--preset", "test", "--workers", args.workers, *ow])
    masks = []
    if mask_args:
        run(title, ["train", "predict", "--ckpt_path", ckpt, "--data.path", f["synth"],
                    "--out", f["masks"], *ow], section=sec)
        masks = ["--masks", f["masks"]]
    run(title, ["data", "clouds", f["synth"], f["clouds"], *(masks or ["--labels", "truth"]),
                "--workers", args.workers, *ow], section=sec)
    run(title, ["skeleton", "batch", f["clouds"], f["skeletons"], "--method", "graph",
                "--workers", args.workers, *ow], section=sec)
    run(title, ["data", "export-pw", f["synth"], f["clouds"], f["export"], "--skeletons",
                f["skeletons"], *masks, "--points", 512, "--workers", args.workers, *ow],
        section=sec)
    figdir = out / "figures" / "vigor_learned"
    _, cmp = run(title, ["vigor", "compare", f["export"], "--configs", "pointnet,viewcnn",
                         "--folds", args.vigor_folds, "--work", vd / "fits", "--out", figdir,
                         "--trainer-arg=--trainer.max_epochs=30", "--json", *ow],
                 parse_json=True, section=sec)
    from skeleton.vigor.features import KICHERER, MILLAN, OURS

    order = [OURS, MILLAN, KICHERER] + sorted(set(cmp["models"]) - {OURS, MILLAN, KICHERER})
    sec.tables.append(Table(
        [{"model": name, "R² mean": m["r2_mean"], "R² std": m["r2_std"],
          "RMSE mean (kg)": m["rmse_mean"], "RMSE std (kg)": m["rmse_std"],
          "fit (s)": m.get("fit_seconds_mean", float("nan"))}
         for name in order if (m := cmp["models"].get(name)) is not None],
        caption=f"{cmp['n_vines']} vines of a separate set (preset test, seed {args.seed + 1}, "
                f"field pruning weights), {'predicted masks' if mask_args else 'true labels'} "
                f"and estimated depth; every model on the same {cmp['folds']} random 70/30 "
                "splits; the learned models train from scratch for 30 epochs per split on "
                f"{cmp['n_vines'] - max(1, -(-3 * cmp['n_vines'] // 10))} vines, far too few for "
                "them: docs/vigor.md has the 519-vine study, where the best one matches the "
                "linear model (R² 0.866 against 0.862)"))
    for png, caption in (("compare.png", "every model on the same splits: test R² and RMSE"),
                         ("predicted_ours.png", "linear five-feature model"),
                         ("predicted_pointnet.png", "PointNet on the cane + cordon cloud"),
                         ("predicted_viewcnn.png", "CNN on the 14 views' cane shares")):
        if (figdir / png).exists():
            sec.figures.append((str((figdir / png).relative_to(out)),
                                caption + ("" if png == "compare.png" else
                                           ": each vine's mean prediction while in a test split")))


def _figures(sec: Section, folder: Path, outdir: Path, captions: dict[str, str] | None = None) -> None:
    for png in sorted(folder.glob("*.png")):
        cap = (captions or {}).get(png.name, png.stem.replace("_", " "))
        sec.figures.append((str(png.relative_to(outdir)), cap))


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    ow = ["--overwrite"] if args.overwrite else []
    data, masks, clouds, skels = (out / n for n in ("synth.h5", "masks.h5", "clouds.h5", "skeletons.h5"))
    report = Report(
        "vineskel demo",
        f"The pipeline of Schneider et al. (3D skeletonization of complex grapevines) on "
        f"{args.scans} synthetic scans (preset {args.preset}, seed {args.seed}): stereo scans "
        f"→ segmentation → fused clouds → skeletons → evaluation → pruning weight → canes and "
        f"cut points.")
    run = Runner(report, quiet_stdout=args.json)
    t_start = time.perf_counter()

    sec, _ = run("1. Synthetic scans", ["data", "synth", data, "--scans", args.scans, "--seed",
                                         args.seed, "--preset", args.preset, "--workers",
                                         args.workers, *ow])
    run("1. Synthetic scans", ["data", "check", data], section=sec)
    _, info = run("1. Synthetic scans", ["data", "info", data, "--json"], parse_json=True, section=sec)
    sec.tables.append(Table([{"scan": s["scan_id"],
                              "pruning weight (kg)": s["attrs"].get("pruning_weight_kg"),
                              "pole distance (m)": s["attrs"].get("pole_distance_m"),
                              "labelled images": sum(v["labelled_images"] for v in s["pairs"].values())}
                             for s in info["scans"]], caption="scans in the synthetic set"))
    first = info["scans"][0]["scan_id"]
    figdir = out / "figures" / "scan"
    run("1. Synthetic scans", ["data", "show", data, "--scan", first, "--out", figdir, *ow], section=sec)
    _figures(sec, figdir, out)

    sec = report.section("2. Segmentation")
    mask_args: list = []
    if args.segmentation == "truth":
        sec.text.append("Masks: the synthetic true labels (--segmentation truth); no model runs.")
    else:
        from training.shipped import resolve_checkpoint

        ckpt = args.ckpt
        if args.segmentation == "train":
            ckpt_dir = out / "train"
            run("2. Segmentation", ["train", "fit", "--config", "unet-quick",
                                    "--data.path", data, "--trainer.default_root_dir", ckpt_dir,
                                    # checkpoints go under the logger's folder, not the root dir
                                    "--trainer.logger.init_args.save_dir", ckpt_dir],
                section=sec)
            found = sorted(ckpt_dir.rglob("last.ckpt")) or sorted(ckpt_dir.rglob("*.ckpt"))
            if not found:
                raise VineError("demo: training wrote no checkpoint")
            ckpt = str(found[0])
        elif not Path(resolve_checkpoint(ckpt)).is_file():
            raise VineError(f"demo: no checkpoint at {ckpt}; use --segmentation train or truth")
        run("2. Segmentation", ["train", "predict", "--ckpt_path", ckpt, "--data.path", data,
                                "--out", masks, *ow],
            section=sec)
        mask_args = ["--masks", masks]
        from vinedata.scores import mask_scores

        scores = mask_scores(data, masks)
        sec.tables.append(Table(
            [{"class": c, "precision": v.get("precision", float("nan")),
              "recall": v.get("recall", float("nan")), "F1": v["f1"]} for c, v in scores.items()],
            caption="predicted masks against the true labels, every image "
                    "(vinedata.scores.mask_scores); the checkpoint never saw these scans"))

    (out / "figures" / "clouds").mkdir(parents=True, exist_ok=True)
    sec, _ = run("3. Fused point clouds", ["data", "clouds", data, clouds, *(mask_args or ["--labels", "truth"]),
                                           "--workers", args.workers, "--preview", out / "figures" / "clouds", *ow])
    _figures(sec, out / "figures" / "clouds", out)
    from vinedata.clouds.file import cloud_scan_ids, load_scan_cloud

    truth_pole = {s["scan_id"]: s["attrs"].get("pole_distance_m") for s in info["scans"]}
    rows = []
    for sid in cloud_scan_ids(clouds):
        pole = load_scan_cloud(clouds, sid).pole
        rows.append({"scan": sid, "measured pole distance (m)": pole.get("pole_distance_m"),
                     "generator's (m)": truth_pole.get(sid),
                     "from": pole.get("source", pole.get("reason", ""))})
    sec.tables.append(Table(rows, caption="pole distance measured from the fused cloud's post "
                                          "(what vine vigor uses) against the generator's value"))

    sec = report.section("4. Skeletons")
    for i, (method, extra) in enumerate((("graph", []), ("graph", ["--no-close-cycles"]),
                                         ("laplacian", []), ("adtree", []))):
        run("4. Skeletons", ["skeleton", "batch", clouds, skels, "--method", method, *extra,
                             "--workers", args.workers, *(ow if i == 0 else ["--append"])],
            section=sec)
    skdir = out / "figures" / "skeletons"
    skdir.mkdir(parents=True, exist_ok=True)
    for method in ("graph", "laplacian", "adtree"):
        png = skdir / f"{first}_{method}.png"
        run("4. Skeletons", ["skeleton", "show", skels, "--scan", first, "--method", method,
                             "--cloud", clouds, "--out", png, "--overwrite"], section=sec)
        sec.figures.append((str(png.relative_to(out)), f"{first}: {method} skeleton over its cloud"))

    evaldir = out / "figures" / "evaluate"
    sec, ev = run("5. Skeleton evaluation", ["skeleton", "evaluate", data, clouds, *mask_args,
                                             "--skeletons", skels,
                                             "--methods", "graph,graph-paper,graph-nocycles,laplacian,adtree",
                                             "--canes", "--workers", args.workers, "--json",
                                             "--out", evaldir, "--overwrite"],
                  parse_json=True)
    cols = {"iou": "reprojection IoU", "clusters": "clusters", "true_clusters": "true clusters",
            "f1": "GT F1 @1 cm", "precision": "GT precision", "recall": "GT recall",
            "median_radius_error_mm": "median radius error (mm)", "junction_recall": "junction recall",
            "cane_f1": "cane F1", "cane_attribution_accuracy": "cane attribution",
            }
    sec.tables.append(Table([{"method": m, **{label: v.get(k, float("nan")) for k, label in cols.items()}}
                             for m, v in ev["summary"].items()],
                            caption=f"mean over {len(ev['scans']) // max(1, len(ev['methods']))} scans; "
                                    "IoU against the " + ("predicted" if mask_args else "true") +
                                    " cane+cordon masks",
                            # means of counts: one decimal (3.9 clusters, not 3.900)
                            decimals={"clusters": 1, "true clusters": 1}))
    sec.figures.append((str((evaldir / "comparison.png").relative_to(out)),
                        "reprojection IoU and clusters per method (paper Fig. 7)"))
    for png in ev.get("overlays", [])[:4]:
        sec.figures.append((str(Path(png).relative_to(out.resolve()) if Path(png).is_absolute()
                                else Path(png).relative_to(out)),
                            Path(png).stem + " (green: model on cane, orange: cane without model, "
                                             "red: model without cane)"))

    vigdir = out / "figures" / "vigor"
    sec, vg = run("6. Pruning weight", ["vigor", "evaluate", data, "--clouds", clouds, "--skeletons",
                                        skels, *mask_args, "--folds", args.folds, "--json",
                                        "--out", vigdir, "--overwrite"], parse_json=True)
    rows = []
    for src, res in vg["sources"].items():
        for name, m in res["models"].items():
            rows.append({"masks": src, "model": name, "R² mean": m["r2_mean"], "R² std": m["r2_std"],
                         "RMSE mean (kg)": m["rmse_mean"], "RMSE std (kg)": m["rmse_std"]})
    for name, m in vg.get("ceiling", {}).get("models", {}).items():
        rows.append({"masks": "truth", "model": name, "R² mean": m["r2_mean"], "R² std": m["r2_std"],
                     "RMSE mean (kg)": m["rmse_mean"], "RMSE std (kg)": m["rmse_std"]})
    sec.tables.append(Table(rows, caption=f"{vg['n_vines']} vines, test R² and RMSE over "
                                          f"{vg['folds']} random 70/30 splits (paper Table I)"))
    if vg["n_vines"] < 20:
        sec.text.append(f"Only {vg['n_vines']} vines: a 30% test split holds "
                        f"{max(1, round(0.3 * vg['n_vines']))} of them, so these R² values are "
                        "noise (their out-of-split predictions still set the canes stage's "
                        "balanced rule); the vigor set below has enough vines.")
    _figures(sec, vigdir, out)
    if args.vigor_scans > 0:
        _vigor_set(run, args, out, ow, mask_args, ckpt if mask_args else None)

    # the vigor model's prediction for each vine (from splits that held it out) sets how many
    # nodes the balanced rule keeps: the pruning-weight estimate becomes cut points
    src = vg["sources"].get("predicted") or next(iter(vg["sources"].values()))
    weights = out / "predicted_pruning_weights.json"
    from vinedata.atomic import atomic_path

    with atomic_path(weights, overwrite=True) as tmp:
        Path(tmp).write_text(json.dumps(src["predicted_kg"], indent=1, sort_keys=True) + "\n")
    canes_dir = out / "figures" / "canes"
    sec, cn = run("7. Canes and cut points", ["skeleton", "canes", skels, out / "canes.json",
                                              "--rule", "balanced", "--pruning-weights", weights,
                                              "--figures", canes_dir, "--json", "--overwrite"],
                  parse_json=True)
    sec.tables.append(Table([{"scan": r["scan"], "canes of this vine": r["own_canes"],
                              "laterals": r["laterals"], "fragments": r["fragments"],
                              "neighbours' canes": r["neighbour_canes"],
                              "predicted pruning weight (kg)": src["predicted_kg"].get(r["scan"]),
                              "cuts": r["cuts"], "nodes kept": r["kept_nodes"]}
                             for r in cn["scans"]],
                            caption='per-cane model and Concord\'s "30 + 10" balanced pruning '
                                    "from each vine's predicted pruning weight (docs/canes.md); "
                                    "canes.json is the robot's input"))
    for png in sorted(canes_dir.glob("*_canes.png"))[:2]:
        sec.figures.append((str(png.relative_to(out)), f"{png.stem.split('_')[0]}: canes by "
                            "source vine, cut points (x: nodes kept, o: cane removed)"))

    seconds = time.perf_counter() - t_start
    report.intro += f" Total time {seconds:.0f} s."
    md, ht = report.write(out)
    sys.stderr.write(f"\nreport: {ht}\n        {md}\n")
    if args.json:
        from vinedata.cli_util import print_json

        print_json(_summary(report, out, md, ht, seconds))
    return 0


def _summary(report: Report, out: Path, md: Path, ht: Path, seconds: float) -> dict[str, Any]:
    """The --json document: the report's stages with their commands, tables and figures."""
    return {"out": str(out), "report_html": str(ht), "report_md": str(md), "seconds": seconds,
            "stages": [{"title": s.title, "commands": s.command.splitlines(),
                        "seconds": s.seconds, "text": s.text,
                        "tables": [{"caption": t.caption, "rows": t.rows} for t in s.tables],
                        "figures": [str(out / path) for path, _ in s.figures]}
                       for s in report.sections]}
