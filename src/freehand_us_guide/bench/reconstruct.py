"""Benchmark: PLUS's 21-frame spine-phantom sweep reconstructed with its NN_MEAN and LN_MAXI configs.

``plus_nn_mean_s`` is the median time of reconstruct() (paste + STICK hole filling) for NN_MEAN,
after one untimed run that loads or compiles the numba kernels; loading the sequence is timed
separately. The last line printed is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from ..io.plus import frame_transforms, plus_data_dir, read_plus_config, read_plus_sequence
from ..reconstruction import reconstruct

DEFAULT_DATA = plus_data_dir()


def _median_time(function, repeats: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), result


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench reconstruct", description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA,
                        help="folder with the PLUS regression data (default: ../shared/data/plus)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    sequence_path = args.data / "SpinePhantomFreehand.igs.mha"
    if not sequence_path.exists():
        print(f"bench reconstruct: {sequence_path} not found", flush=True)
        return 1
    load_s, sequence = _median_time(lambda: read_plus_sequence(sequence_path), 3)
    report = {"bench": "reconstruct", "frames": int(len(sequence.images)),
              "pixels_per_frame": int(sequence.images[0].size), "plus_load_s": round(load_s, 4)}
    for name, key in (("NN_MEAN", "plus_nn_mean_s"), ("LN_MAXI", "plus_ln_maxi_s")):
        config = read_plus_config(args.data / f"PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_{name}.xml")
        matrices, valid = frame_transforms(sequence, config)

        def run():
            return reconstruct(sequence.images, matrices, config.reconstruction, valid=valid)

        start = time.perf_counter()
        run()
        report[f"{key[:-2]}_first_s"] = round(time.perf_counter() - start, 4)
        seconds, result = _median_time(run, args.repeats)
        report[key] = round(seconds, 4)
        print(f"{name}: median {seconds:.3f} s over {args.repeats} runs, grid {result.volume.grid.shape}, "
              f"{np.count_nonzero(result.accumulation)} voxels hit, {result.voxels_filled} filled", flush=True)
    report["goal_s"] = 1.0
    print(json.dumps(report))
    return 0
