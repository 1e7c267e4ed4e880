"""The clips of a `physmotion bench --save-results` folder with their ground truth, for the scripts that
score a run again (reanchor_share, vel_where)."""

import json
import sys
from pathlib import Path

from physmotion.bench.synth import make_clip


def saved_clips(folder: Path):
    """(seed, clip, result, ground truth) for every clip and seed of the run; the ground truth is made again
    from the clip name with the noise preset and seed bench.json names. With `--seeds N` the results lie in
    one seed<S>/ folder per seed, as bench.run_bench saves them. A missing result file: SystemExit(2)."""
    cfg = json.loads((folder / "bench.json").read_text())["config"]
    n_seeds = cfg.get("seeds", 1)
    for seed in range(cfg["seed"], cfg["seed"] + n_seeds):
        sub = folder / f"seed{seed}" if n_seeds > 1 else folder
        for clip in cfg["clips"]:
            path = sub / f"{clip}.result.json"
            if not path.exists():
                print(f"{path} is missing; run the bench with --save-results", file=sys.stderr)
                raise SystemExit(2)
            _, gt = make_clip(
                clip, seed=seed, layout=cfg["layout"], noise=cfg["noise"], max_frames=cfg.get("max_frames")
            )
            yield seed, clip, json.loads(path.read_text()), gt
