#!/usr/bin/env python3
"""Writes the "Initialization network" section of models/<category>/MODEL_CARD.md from the run's files:
init_training/log.jsonl (losses, wall time), init_training/checkpoint/state.json (the run's settings) and
the held-out figures written by `sdfest train eval-init --json` (init_quality.json, init_quality_clean.json).

    python3 models/init_card.py mug

The section sits between the markers below and is replaced on each run; the rest of the card is kept.
"""
import json
import statistics
import sys
from pathlib import Path

# Run history the files do not record.
NOTES = {
    "mug": " Iterations 8,001–8,500 of this run were drawn with the augmentation (the switch described in "
           "models/README.md); the run then went on from its 8,500 checkpoint on clean views.",
}

# Trained networks that category.toml deliberately does not name, and why.
NOT_ENABLED = {
    "can": "the grid search maps cans better: 10°2cm 0.82 against 0.73 with this network on the 12-scene "
           "sequence protocol, and on the shipped sample the network's start let the fit grow the can into "
           "the table (20 mm off against 14 mm). To use it anyway, add `init = \"init.safetensors\"` to "
           "`category.toml`.",
}

# What the figures below mean for the category, beyond the numbers.
FIGURE_NOTES = {
    "can": "The up axis comes out upside down in about half the views (the procedural can's top and bottom "
           "differ only by a few millimetres of taper and inset): the mapping pipeline therefore also fits every "
           "seed hypothesis of a rotationally symmetric category upside down and keeps the lower residual.",
    "laptop": "An open laptop is nearly symmetric under the half-turn that swaps base and lid (same width and "
              "depth, 5–24 mm thick slabs), a likely cause of the median rotation error above 90° in the tables "
              "(not measured per view).",
}

BEGIN = "<!-- init-network:begin -->"
END = "<!-- init-network:end -->"


def wall_time(lines):
    """Sum of the run segments' wall times (the log's clock restarts with each resumed run)."""
    total, last = 0.0, 0.0
    for line in lines:
        s = line["seconds"]
        if s < last:
            total += last
        last = s
    return total + last


def quality_rows(q, symmetric):
    rows = [
        ("median position error", f"{1e3 * q['median_position_error_m']:.1f} mm"),
        ("median scale error", f"{1e3 * q['median_scale_error_m']:.1f} mm ({100 * q['median_relative_scale_error']:.1f} %)"),
        ("true cell is the top-1 cell", f"{100 * q['top1_cell']:.1f} %"),
        ("top-1 cell is the true cell or a neighbour", f"{100 * q['top1_with_neighbours']:.1f} %"),
        ("median rotation error of the top-1 cell" + (" (up axis)" if symmetric else ""), f"{q['median_rotation_error_deg']:.1f}°"),
        ("median latent RMS error", f"{q['median_latent_rms']:.2f}"),
    ]
    if symmetric and q.get("symmetric_with_neighbours") is not None:
        rows.insert(4, ("symmetry axis within the neighbour radius", f"{100 * q['symmetric_with_neighbours']:.1f} %"))
    return rows


def main(category):
    root = Path(__file__).resolve().parent / category
    run = root / "init_training"
    lines = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines() if l.strip()]
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    cfg = state["config"]
    net = cfg["network"]
    last = lines[-10:]
    mean = lambda k: statistics.mean(x["loss"][k] for x in last)
    toml = (root / "category.toml").read_text()
    symmetric = 'symmetry = "y"' in toml
    installed = 'init = "init.safetensors"' in toml
    out = [BEGIN, "", "## Initialization network", ""]
    if not installed and category in NOT_ENABLED:
        status = "trained and shipped as `init.safetensors`, not enabled"
    else:
        status = "shipped" if installed else "in training, not used by the pipeline"
    out.append(
        f"Status: **{status}** — "
        f"iteration {state['iteration']} of a run set to {cfg['iterations']}"
        + ("; `category.toml` names `init.safetensors`, so `sdfest map` uses it (`--initializer auto`)." if installed else
           ("; `category.toml` does not name it, so `--initializer auto` uses the grid search: " + NOT_ENABLED[category]
            if category in NOT_ENABLED else
            "; the weights are the run's checkpoint (`init_training/checkpoint/weights.safetensors`)."))
    )
    out += ["", "Training command (the run's settings; with a larger `--iterations` it continues from the checkpoint):", "", "```sh"]
    out.append(
        f"cargo run --release -- train init --category {category} --iterations {cfg['iterations']} "
        f"--points {cfg['max_points']} --backbone {','.join(map(str, net['backbone']))} "
        f"--head {','.join(map(str, net['head']))} --checkpoint-every {cfg['checkpoint_every']} "
        f"--clean-iterations {cfg.get('clean_iterations', 0)} --seed {cfg['seed']} --resume"
    )
    out += ["```", ""]
    # Learning-rate schedule from the log (lines before the lr was logged ran at the 1e-3 default).
    changes, current = [], None
    for line in lines:
        lr = line.get("learning_rate") or 1e-3
        if lr != current:
            changes.append((line["iteration"], lr))
            current = lr
    if len(changes) > 1:
        steps = ", then ".join(f"{lr:g} from iteration {it}" for it, lr in changes[1:])
        out.append(f"Learning rate {changes[0][1]:g}, then {steps} (resumed with `--learning-rate`).")
        out.append("")
    out.append(f"- Iterations: {state['iteration']} (batch {cfg['batch_size']}, Adam lr {cfg['learning_rate']} at the end); "
               f"wall time {wall_time(lines) / 3600:.2f} h on the 2-core machine, sharing it with other runs.")
    out.append(f"- Loss at the end (mean of the last {len(last)} logged batches): total {mean('total'):.3f}, latent MSE "
               f"{mean('latent'):.3f}, position RMS {1e3 * (3 * mean('position')) ** 0.5:.1f} mm, scale RMS "
               f"{1e3 * mean('scale') ** 0.5:.1f} mm, orientation cross-entropy {mean('orientation'):.3f} "
               f"(uniform: ln 576 = 6.356).")
    out.append("- Log: `init_training/log.jsonl`; checkpoint (weights, Adam state, settings): `init_training/checkpoint/`.")
    out += ["", "What differs from the original (method §3) and why:", ""]
    out.append(f"- Widths {net['backbone']} / {net['head']} instead of [128,128,128,128,1024] / [512,256,128], and "
               f"{cfg['max_points']} instead of 2500 points per set: a step of the SDFEst network on 2500 points took "
               "~9 s on burn autodiff here; these widths and 256 points take 0.13 s with the hand-written passes "
               "(BENCHMARKS.md). At inference 8 random subsets of that size are run as one batch and their outputs "
               "averaged (`sdfest::init::network_init::predict_subsets`; the held-out figures below use the same).")
    if cfg.get("clean_iterations", 0) >= state["iteration"]:
        out.append("- Views without the method §3.4 mask noise, outlier depth and blur (clean masked renders): "
                   "with them from the start the orientation cross-entropy stayed at chance for 3,500 "
                   "iterations (`init_spec_augmentation_log.jsonl`), and switching to them after clean "
                   "training destroyed what was learned (models/README.md)." + NOTES.get(category, ""))
    else:
        out.append(f"- Curriculum: the first {cfg.get('clean_iterations', 0)} iterations on clean views, the rest "
                   "with the method §3.4 augmentation." + NOTES.get(category, ""))
    out.append("- Horizontal image position drawn from U(−320, 320) px, not the original's U(−320, 240) (method §3.4 bug); "
               "views with fewer than 50 points redrawn.")
    out.append("- 500,000 iterations in the original (GPU); the iteration count here is what 2 cores allowed.")
    for name, title in [("init_quality.json", "method §3.4 views (mask noise, outliers, blur)"),
                        ("init_quality_clean.json", "clean views (no augmentation)")]:
        p = root / name
        if not p.is_file():
            continue
        rec = json.loads(p.read_text())
        q = rec["quality"]
        out += ["", f"Held-out figures, {q['views']} {title}, never trained on (seed stream offset 1,000,000), "
                f"{rec.get('subsets', 1)} point subset(s) per view:", ""]
        out += ["| figure | value |", "|---|---|"]
        out += [f"| {k} | {v} |" for k, v in quality_rows(q, symmetric)]
        clean = " --clean" if not rec["augmented"] else ""
        subsets = rec.get("subsets", 1)
        out += ["", "```sh",
                f"cargo run --release -- train eval-init --category {category} --weights {Path(rec['weights']).as_posix()} "
                f"--views {q['views']} --seed {rec['seed']} --subsets {subsets}{clean}", "```"]
    if category in FIGURE_NOTES:
        out += ["", FIGURE_NOTES[category]]
    out += ["", END]
    card = root / "MODEL_CARD.md"
    text = card.read_text() if card.is_file() else f"# {category}\n"
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1] if END in rest else ""
        text = head.rstrip() + "\n\n" + "\n".join(out) + tail
    else:
        text = text.rstrip() + "\n\n" + "\n".join(out) + "\n"
    card.write_text(text)
    print(f"wrote {card}")


if __name__ == "__main__":
    for c in sys.argv[1:]:
        main(c)
