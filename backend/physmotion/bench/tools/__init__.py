"""Measurement tools, each run as `.venv/bin/python -m physmotion.bench.tools.<name> --help` (figures, not tests):

- mini: one physics configuration on the first N frames of the training clips (the mini bench)
- open_loop: how fast the simulated body leaves the kinematic track with no optimization
- diag_clip: one clip frame by frame: velocity error, joint jitter, slides, re-anchorings, the loss split
- skate: every slide the benchmark counts on a clip, listed
- vel_where: where a saved run's velocity error sits (frame within the window, pelvis or limbs)
- vel_parts: what a saved run's velocity error is made of (camera axis, slow drift or fast wobble)
- reanchor_share: how much of a saved run's error sits at its re-anchorings
- rollout_cost: cost of one scored rollout under several physics configurations, side by side
- scaling: rollouts per second of the local pool and of Ray actors against the number of workers
- segments: parallel segments against one segment (wall time, rollouts per second, seam jumps)
- kinematic: the kinematic stage alone (stage timings, scores; --against another checkout)
- kinematic_feet: the kinematic stage alone, with how much its planted feet move
- ground_sample: the ground-plane estimate on the bundled real video against its lab calibration
- measure_video: detection speed and size per video, decode memory
- detect_overlay: a detections file's skeleton drawn on a few frames of its video, into one PNG
- load_test: the service under concurrent clients and idle event streams
- kinematic_cache: helper, the kinematic stage kept on disk between runs (mini, open_loop, skate, ...)
- saved_bench: helper, the clips of a `physmotion bench --save-results` folder with their ground truth
"""
