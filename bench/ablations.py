#!/usr/bin/env python3
"""The ablation study of docs/ablations.md: ORR on / off, m_C vs m_U vs CutMix,
AFKD vs plain KD vs no distillation, trained and scored in miniature.

    python3 bench/ablations.py run       # everything from scratch (hours on 2 cores)
    python3 bench/ablations.py rescore   # re-score the committed raw results (seconds)
    python3 bench/ablations.py rescore --check   # ... and compare with the committed files

The plan is `configs/ablation/study.json`: the training data, the benchmark seeds
and every variant as a base config plus `--set` overrides. `run` generates the data
with `ortrack synth`, trains the teachers (`ortrack train`), distils the students
(`ortrack distill`), copies each final checkpoint to `models/ablation/`, tracks the
benchmark with `ortrack eval` into `docs/ablations/results/<variant>/<set>/` and keeps
the ground truth and occlusion levels in `docs/ablations/gt/`; finished steps are
skipped when it is run again. `rescore` reads only those committed files: it scores
each result with `ortrack analyze --json` and computes 95% bootstrap confidence
intervals over sequences (and over paired per-sequence differences), then writes
`docs/ablations.json`, the tables between the markers of `docs/ablations.md`, and
`docs/ablations/success_by_occlusion.svg`.

Standard library only. `--ortrack` names the binary (default: target/release/ortrack,
built with `cargo build --release` if missing).
"""

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from common import bootstrap_ci, mean, ortrack_binary, sh

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "configs/ablation/study.json"
MODELS = ROOT / "models/ablation"
DOCS = ROOT / "docs/ablations"
RESULTS = DOCS / "results"
GT = DOCS / "gt"
LEVELS = ["none", "light", "moderate", "heavy"]
# The teachers' shared starting point (study.json `teacher_warmup`), scored beside the
# variants as a reference row when its results exist.
WARMUP = "teacher_warmup"


def log(msg):
    print(f"[ablations] {msg}", file=sys.stderr, flush=True)


def eval_sets(plan):
    """(name, synth arguments) of every evaluation set."""
    b = plan["benchmark"]
    sets = [(f"bench_{s}", ["--preset", b["preset"], "--seed", s]) for s in b["seeds"]]
    h = b.get("heavy")
    if h:
        sets.append(
            (f"heavy_{h['seed']}", ["--preset", h["preset"], "--occlusion", h["occlusion"], "--seed", h["seed"]])
        )
    return sets


def last_checkpoint(run_dir):
    ckpts = sorted((run_dir / "checkpoints").glob("ep*.safetensors"))
    ckpts = [c for c in ckpts if not c.name.endswith(".train.safetensors")]
    if not ckpts:
        raise SystemExit(f"{run_dir}: no epoch checkpoint")
    return ckpts[-1]


def train_run(bin_, v, run_dir, log_file, work, env, kind="teacher", teacher=None):
    """One `ortrack train` / `ortrack distill` run of the plan entry `v` into `run_dir`,
    continued with `--resume` where `run_dir` already holds checkpoints."""
    cmd = [bin_, "train" if kind == "teacher" else "distill"]
    if teacher is not None:
        cmd += ["--teacher", teacher]
    cmd += ["--config", ROOT / v["config"], "--data", f"GOT10K={work / 'synth-train'}", "--output", run_dir, "--no-progress"]
    for s in v["set"]:
        cmd += ["--set", s]
    if (run_dir / "checkpoints").is_dir():
        cmd.append("--resume")
    with open(log_file, "a") as f:
        sh(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)


def train_warmup(bin_, plan, work, env):
    """The teachers' shared first epochs (`teacher_warmup` in the plan): one run, no ORR,
    that every teacher continues from, as the paper's teachers all start from the same
    pretrained backbone. Skipped when its run has finished; its final checkpoint is
    kept as `models/ablation/teacher_warmup.safetensors` and scored as a reference."""
    w = plan.get(WARMUP)
    if w is None:
        return None
    run_dir = work / "runs" / WARMUP
    done = work / "runs" / f"{WARMUP}.done"
    if not done.exists():
        log(f"{WARMUP}: training")
        train_run(bin_, w, run_dir, work / f"{WARMUP}.log", work, env)
        done.write_text(str(last_checkpoint(run_dir)) + "\n")
    out = MODELS / f"{WARMUP}.safetensors"
    if not out.exists():
        MODELS.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(last_checkpoint(run_dir), out)
    return run_dir


def train_variant(bin_, plan, name, work, env, warmup=None):
    v = plan["variants"][name]
    out = MODELS / f"{name}.safetensors"
    if out.exists():
        log(f"{name}: {out.relative_to(ROOT)} exists, not retrained")
        return
    run_dir = work / "runs" / name
    if v["kind"] == "teacher" and warmup is not None and not (run_dir / "checkpoints").is_dir():
        # A teacher starts as a copy of the shared warmup run and resumes it with its
        # own config: the same weights, optimiser moments and data position.
        shutil.copytree(warmup, run_dir)
    log(f"{name}: training")
    train_run(bin_, v, run_dir, work / f"{name}.log", work, env, kind=v["kind"],
              teacher=MODELS / f"{v['teacher']}.safetensors" if v["kind"] == "student" else None)
    MODELS.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(last_checkpoint(run_dir), out)


def run(args):
    plan = json.loads(PLAN.read_text())
    bin_ = ortrack_binary(args.ortrack)
    work = Path(args.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    if not (work / "synth-train").is_dir():
        sh([bin_, "synth", *plan["training_data"]["synth"], "--out", work / "synth-train"], env=env)
    variants = plan["variants"]
    teachers = [n for n, v in variants.items() if v["kind"] == "teacher"]
    students = [n for n, v in variants.items() if v["kind"] == "student"]
    # The warmup runs alone, so it gets every thread the jobs would share.
    warm_env = dict(env, RAYON_NUM_THREADS=str(args.threads * args.jobs))
    warmup = None
    if any(not (MODELS / f"{n}.safetensors").exists() for n in [*teachers, WARMUP]):
        warmup = train_warmup(bin_, plan, work, warm_env)
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda n: train_variant(bin_, plan, n, work, env, warmup), teachers))
        list(pool.map(lambda n: train_variant(bin_, plan, n, work, env), students))
    for set_name, synth_args in eval_sets(plan):
        root = work / "evalsets" / set_name
        if not root.is_dir():
            summary = subprocess.run(
                [str(c) for c in [bin_, "synth", *synth_args, "--out", root, "--json"]],
                check=True, env=env, capture_output=True, text=True,
            ).stdout
            (work / "evalsets" / f"{set_name}.json").write_text(summary)
        # Ground truth under the names `ortrack eval` gives the UAV123-layout sequences
        # (`uav_<name>`), and each sequence's occlusion level and attributes beside it.
        gt = GT / set_name
        gt.mkdir(parents=True, exist_ok=True)
        for f in sorted((root / "anno/UAV123").glob("*.txt")):
            shutil.copyfile(f, gt / f"uav_{f.name}")
        summary = json.loads((work / "evalsets" / f"{set_name}.json").read_text())
        levels = {f"uav_{s['name']}": {"occlusion": s["occlusion"], "attributes": s["attributes"]}
                  for s in summary["sequences"]}
        (GT / f"{set_name}.json").write_text(json.dumps(levels, indent=1, sort_keys=True) + "\n")
        scored = [*variants, *([WARMUP] if (MODELS / f"{WARMUP}.safetensors").exists() else [])]
        for name in scored:
            out = RESULTS / name / set_name
            # Finished earlier: boxes for every sequence (the timing files, which
            # `ortrack eval` would need to skip them itself, are deleted below).
            if not (out.is_dir() and all((out / f.name).exists() for f in gt.glob("*.txt"))):
                sh([bin_, "eval", "--benchmark", "uav123-layout", "--root", root,
                    "--checkpoint", MODELS / f"{name}.safetensors", "--output", out,
                    "--jobs", str(args.jobs), "--threads", "1"], env=env)
            # The eval runner's timing files: speed is not what this study measures.
            for t in out.glob("*_time.txt"):
                t.unlink()
    rescore(args)


# ---------------------------------------------------------------- statistics


def reference_models():
    """Models scored beside the variants without being one: the shared warmup, where
    its results exist."""
    return [WARMUP] if (RESULTS / WARMUP).is_dir() else []


def by_occlusion(rows):
    """Mean AUC per occlusion level present in `rows` of (sequence, scores, level)."""
    return {lv: mean([x[1]["auc"] for x in rows if x[2] == lv]) for lv in LEVELS
            if any(x[2] == lv for x in rows)}


def scores(bin_, plan, set_name):
    """{variant: {sequence: per-sequence scores}} from `ortrack analyze`, plus
    `keep_initial_box`: the trivial tracker that never moves the initial box (the
    floor any tracker must clear), and the shared warmup (see `references`)."""
    with tempfile.TemporaryDirectory() as tmp:
        for f in sorted((GT / set_name).glob("*.txt")):
            lines = f.read_text().splitlines()
            (Path(tmp) / f.name).write_text("\n".join([lines[0]] * len(lines)) + "\n")
        cmd = [bin_, "analyze", "--anno", GT / set_name, "--json", "--results", f"{tmp}=keep_initial_box"]
        scored = [*plan["variants"], *reference_models()]
        for name in scored:
            cmd += ["--results", f"{RESULTS / name / set_name}={name}"]
        out = subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True).stdout
    doc = json.loads(out)
    return {n: doc["trackers"][n]["per_sequence"] for n in [*scored, "keep_initial_box"]}


def rescore(args):
    plan = json.loads(PLAN.read_text())
    bin_ = ortrack_binary(args.ortrack)
    boot = plan["bootstrap"]
    variants = list(plan["variants"])
    tracked = [*variants, "keep_initial_box", *reference_models()]
    groups = {"bench": [s for s, _ in eval_sets(plan) if s.startswith("bench_")],
              "heavy": [s for s, _ in eval_sets(plan) if s.startswith("heavy_")]}
    # Per group: per variant, the list of (sequence key, scores, occlusion level).
    table = {}
    for group, sets in groups.items():
        rows = {v: [] for v in tracked}
        for s in sets:
            per = scores(bin_, plan, s)
            levels = json.loads((GT / f"{s}.json").read_text())
            for v in tracked:
                for seq, sc in sorted(per[v].items()):
                    rows[v].append((f"{s}/{seq}", sc, levels[seq]["occlusion"]))
        table[group] = rows

    rng = random.Random(boot["seed"])
    res = {"benchmark": {"preset": plan["benchmark"]["preset"], "seeds": plan["benchmark"]["seeds"],
                         "heavy": plan["benchmark"].get("heavy"),
                         "sequences": len(table["bench"][variants[0]])},
           "protocol": "ortrack (success AUC and precision at 20 px, percent; mean over sequences)",
           "bootstrap": boot, "variants": {}, "paired": {}}
    for v in variants:
        spec = plan["variants"][v]
        r = table["bench"][v]
        auc = [x[1]["auc"] for x in r]
        prec = [x[1]["precision"] for x in r]
        occ = [x[1]["auc"] for x in r if x[2] != "none"]
        entry = {
            "kind": spec["kind"], "about": spec["about"], "config": spec["config"], "set": spec["set"],
            "checkpoint": f"models/ablation/{v}.safetensors", "results": f"docs/ablations/results/{v}",
            "auc": mean(auc), "auc_ci95": bootstrap_ci(auc, boot["resamples"], rng),
            "precision": mean(prec), "precision_ci95": bootstrap_ci(prec, boot["resamples"], rng),
            "auc_occluded": mean(occ), "auc_occluded_ci95": bootstrap_ci(occ, boot["resamples"], rng),
            "occluded_sequences": len(occ),
            "auc_by_occlusion": by_occlusion(r),
        }
        if spec["kind"] == "student":
            entry["teacher"] = spec["teacher"]
        elif WARMUP in plan:
            entry["starts_from"] = WARMUP
        h = table["heavy"][v]
        if h:
            ha = [x[1]["auc"] for x in h]
            entry["auc_heavy"] = mean(ha)
            entry["auc_heavy_ci95"] = bootstrap_ci(ha, boot["resamples"], rng)
            entry["precision_heavy"] = mean([x[1]["precision"] for x in h])
        res["variants"][v] = entry
    kib, kibh = table["bench"]["keep_initial_box"], table["heavy"]["keep_initial_box"]
    res["keep_initial_box"] = {
        "about": "the trivial tracker that keeps the initial box on every frame",
        "auc": mean([x[1]["auc"] for x in kib]), "precision": mean([x[1]["precision"] for x in kib]),
        "auc_occluded": mean([x[1]["auc"] for x in kib if x[2] != "none"]),
        "auc_heavy": mean([x[1]["auc"] for x in kibh]) if kibh else None,
        "auc_by_occlusion": by_occlusion(kib),
    }
    if WARMUP in tracked:
        w, wh = table["bench"][WARMUP], table["heavy"][WARMUP]
        wa = [x[1]["auc"] for x in w]
        res[WARMUP] = {
            "about": "the shared warmup every teacher continues from (no ORR)",
            "config": plan[WARMUP]["config"], "set": plan[WARMUP]["set"],
            "checkpoint": f"models/ablation/{WARMUP}.safetensors", "results": f"docs/ablations/results/{WARMUP}",
            "auc": mean(wa), "auc_ci95": bootstrap_ci(wa, boot["resamples"], rng),
            "precision": mean([x[1]["precision"] for x in w]),
            "auc_occluded": mean([x[1]["auc"] for x in w if x[2] != "none"]),
            "auc_heavy": mean([x[1]["auc"] for x in wh]) if wh else None,
            "auc_by_occlusion": by_occlusion(w),
        }
    for a, b in plan["paired"]:
        entry = {}
        for group, suffix in [("bench", ""), ("heavy", "_heavy")]:
            ra, rb = table[group][a], table[group][b]
            if not ra:
                continue
            assert [x[0] for x in ra] == [x[0] for x in rb]
            for metric in ["auc", "precision"]:
                d = [x[1][metric] - y[1][metric] for x, y in zip(ra, rb)]
                entry[f"{metric}_delta{suffix}"] = mean(d)
                entry[f"{metric}_ci95{suffix}" if metric == "precision" else f"ci95{suffix}"] = \
                    bootstrap_ci(d, boot["resamples"], rng)
            d = [x[1]["auc"] - y[1]["auc"] for x, y in zip(ra, rb) if x[2] != "none"]
            if d and group == "bench":
                entry["auc_delta_occluded"] = mean(d)
                entry["ci95_occluded"] = bootstrap_ci(d, boot["resamples"], rng)
        lo, hi = entry["ci95"]
        entry["effect"] = "no measured effect" if lo <= 0 <= hi else ("better" if lo > 0 else "worse")
        paper = plan.get("paper", {}).get(f"{a}-{b}")
        if paper:
            entry["paper"] = paper
        res["paired"][f"{a}-{b}"] = entry
    outputs = {
        ROOT / "docs/ablations.json": json.dumps(res, indent=1) + "\n",
        ROOT / "docs/ablations.md": tables_in(ROOT / "docs/ablations.md", res),
        DOCS / "success_by_occlusion.svg": success_plot(table["bench"], variants),
    }
    if args.check:
        stale = [p for p, text in outputs.items() if not p.exists() or p.read_text() != text]
        for p in stale:
            log(f"{p.relative_to(ROOT)}: differs from what the committed raw results give")
        if stale:
            raise SystemExit(f"rescore --check: {len(stale)} file(s) out of date; run `python3 bench/ablations.py rescore`")
        log("rescore --check: docs/ablations.json, the tables and the plot follow from the raw results")
        return
    DOCS.mkdir(parents=True, exist_ok=True)
    for p, text in outputs.items():
        p.write_text(text)
    log("wrote docs/ablations.json, the tables in docs/ablations.md and docs/ablations/success_by_occlusion.svg")


# ---------------------------------------------------------------- reports


def fmt_ci(ci):
    return f"[{ci[0]:.1f}, {ci[1]:.1f}]"


def tables_in(md, res):
    """The text of `md` with the tables between its markers made from `res`."""
    V, P = res["variants"], res["paired"]
    n = res["benchmark"]["sequences"]
    lines = [
        f"Benchmark: `synth --preset bench` at seeds {', '.join(map(str, res['benchmark']['seeds']))} "
        f"({n} sequences of 300 frames); heavy: the same preset with `--occlusion heavy` at seed "
        f"{res['benchmark']['heavy']['seed']} (24 sequences). AUC and Prec@20 in percent, mean over "
        "sequences, with 95% bootstrap intervals over sequences.",
        "",
        "| variant | what | AUC | 95% CI | Prec@20 | AUC, occluded seqs | AUC, heavy set |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    warmup = [(WARMUP, res[WARMUP])] if WARMUP in res else []
    for name, v in [*V.items(), *warmup]:
        lines.append(
            f"| `{name}` | {v['about']} | {v['auc']:.1f} | {fmt_ci(v['auc_ci95'])} | {v['precision']:.1f} | "
            f"{v['auc_occluded']:.1f} | {float('nan') if v.get('auc_heavy') is None else v['auc_heavy']:.1f} |"
        )
    k = res["keep_initial_box"]
    lines.append(
        f"| keep the initial box | {k['about']} | {k['auc']:.1f} | | {k['precision']:.1f} | "
        f"{k['auc_occluded']:.1f} | {k['auc_heavy']:.1f} |"
    )
    lines += ["", "Paired differences (same sequences; an interval containing 0 is no measured effect):", "",
              "| difference | AUC delta | 95% CI | Prec delta | 95% CI | AUC delta, occluded | AUC delta, heavy set | 95% CI | verdict | paper (Succ. / Prec.) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, p in P.items():
        pp = p.get("paper")
        paper = f"{pp['auc']:+.1f} / {pp['precision']:+.1f}, {pp['source']}" if pp else ""
        lines.append(
            f"| `{name}` | {p['auc_delta']:+.1f} | {fmt_ci(p['ci95'])} | {p['precision_delta']:+.1f} | "
            f"{fmt_ci(p['precision_ci95'])} | {p['auc_delta_occluded']:+.1f} | {p['auc_delta_heavy']:+.1f} | "
            f"{fmt_ci(p['ci95_heavy'])} | {p['effect']} | {paper} |"
        )
    lines += ["", "AUC by the sequence's occlusion level (bench seeds; 24 sequences per level):", "",
              "| variant | " + " | ".join(LEVELS) + " |", "| --- |" + " --- |" * len(LEVELS)]
    for name, v in [*V.items(), *warmup, ("keep the initial box", res["keep_initial_box"])]:
        label = name if name.startswith("keep") else f"`{name}`"
        lines.append(f"| {label} | " + " | ".join(f"{v['auc_by_occlusion'].get(lv, float('nan')):.1f}" for lv in LEVELS) + " |")
    text = md.read_text() if md.exists() else "<!-- tables:begin -->\n<!-- tables:end -->\n"
    begin, end = "<!-- tables:begin -->", "<!-- tables:end -->"
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + "\n".join(lines) + "\n" + end + tail


def success_plot(rows, variants):
    """Success curves (mean over sequences) per occlusion level, one panel each, as SVG text."""
    colours = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2"]
    pw, ph, m = 300, 220, 40
    width = len(LEVELS) * (pw + m) + m
    height = ph + 2 * m + 20 * len(variants)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="11">',
           f'<rect width="{width}" height="{height}" fill="white"/>']
    for li, lv in enumerate(LEVELS):
        x0, y0 = m + li * (pw + m), m
        out.append(f'<rect x="{x0}" y="{y0}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
        out.append(f'<text x="{x0 + pw / 2}" y="{y0 - 8}" text-anchor="middle">occlusion: {lv}</text>')
        for t in range(0, 11, 2):
            out.append(f'<text x="{x0 + pw * t / 10}" y="{y0 + ph + 14}" text-anchor="middle">{t / 10:.1f}</text>')
            out.append(f'<text x="{x0 - 4}" y="{y0 + ph - ph * t / 10 + 4}" text-anchor="end">{t * 10}</text>')
        out.append(f'<text x="{x0 + pw / 2}" y="{y0 + ph + 28}" text-anchor="middle">overlap threshold</text>')
        for vi, v in enumerate(variants):
            curves = [x[1]["success_curve"] for x in rows[v] if x[2] == lv]
            if not curves:
                continue
            c = [mean(col) for col in zip(*curves)]
            k = len(c) - 1
            pts = " ".join(f"{x0 + pw * i / k:.1f},{y0 + ph - ph * val / 100:.1f}" for i, val in enumerate(c))
            dash = ' stroke-dasharray="5,3"' if v.startswith("student") else ""
            out.append(f'<polyline points="{pts}" fill="none" stroke="{colours[vi % 7]}" stroke-width="1.5"{dash}/>')
    for vi, v in enumerate(variants):
        y = ph + 2 * m + 20 * vi + 4
        dash = ' stroke-dasharray="5,3"' if v.startswith("student") else ""
        out.append(f'<line x1="{m}" y1="{y}" x2="{m + 30}" y2="{y}" stroke="{colours[vi % 7]}" stroke-width="2"{dash}/>')
        out.append(f'<text x="{m + 36}" y="{y + 4}">{v}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=["run", "rescore"])
    ap.add_argument("--ortrack", help="the ortrack binary (default: target/release/ortrack)")
    ap.add_argument("--work", default="ablation-work", help="run: folder for data and run directories")
    ap.add_argument("--jobs", type=int, default=2, help="run: trainings / eval sequences at once")
    ap.add_argument("--threads", type=int, default=1, help="run: threads per training")
    ap.add_argument("--check", action="store_true",
                    help="rescore: compare with the committed files instead of writing them (exit 1 if they differ)")
    args = ap.parse_args()
    (run if args.command == "run" else rescore)(args)


if __name__ == "__main__":
    main()
