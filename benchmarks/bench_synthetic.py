"""Throughput of the synthetic dataset writer (images/s, 640x480, one process).

For each scene, renders a dataset into a temporary folder and reports the steady rate (from
the first to the last finished image) and the overall rate (setup included: mesh loading,
diameters, pybullet bodies). The baseline in the same run is one bare TinyRenderer call of
the same scene size, so the figures can be compared across machines as ratios.
Goal (issue 3): at least 8 images/s at 640x480.

    python -m benchmarks.bench_synthetic [--num-images 20] [--width 640 --height 480]
"""

import argparse
import pathlib
import tempfile
import time


def writer_rate(scene: str, num_images: int, width: int, height: int) -> dict:
    """Renders a dataset; returns images, seconds and images/s (steady and overall)."""
    from generators import synthetic

    spec = synthetic.DatasetSpec(scene=scene, num_images=num_images, seed=0, width=width, height=height,
                                 camera_K=synthetic.camera_for(width, height))
    stamps = []
    with tempfile.TemporaryDirectory(prefix="bench-synthetic-") as folder:
        start = time.perf_counter()
        synthetic.generate_dataset(pathlib.Path(folder) / "ds", spec,
                                   progress=lambda done, total: stamps.append(time.perf_counter()))
        total_seconds = time.perf_counter() - start
    steady = (len(stamps) - 1) / max(stamps[-1] - stamps[0], 1e-9)
    return {"images": len(stamps), "seconds": total_seconds, "steady": steady, "overall": len(stamps) / total_seconds}


def bare_render_ms(width: int, height: int, runs: int = 20) -> float:
    """Median ms of one getCameraImage with one object in view (the baseline)."""
    import statistics

    import numpy as np

    from generators import synthetic

    spec = synthetic.DatasetSpec(width=width, height=height, camera_K=synthetic.camera_for(width, height))
    with tempfile.TemporaryDirectory() as work:
        objects = [synthetic.prepare_object(synthetic.select_objects(["duck"])[0], pathlib.Path(work))]
        renderer = synthetic.Renderer(objects, width, height, spec.camera_K, spec.params)
    renderer.place(renderer.bodies[9], np.eye(3), (0.0, 0.0, 800.0))
    light = synthetic.sample_light(np.random.default_rng(0), spec.params) | {"shadow": 0}
    samples = []
    for _ in range(runs):
        begin = time.perf_counter()
        renderer.render(light)
        samples.append(time.perf_counter() - begin)
    renderer.close()
    return 1e3 * statistics.median(samples)


def main(argv=None) -> int:
    """Prints images/s per scene and the bare render baseline."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-images", type=int, default=20, help="images per object folder / occlusion images")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)
    base = bare_render_ms(args.width, args.height)
    print(f"baseline: one bare TinyRenderer call, 1 object, {args.width}x{args.height}: {base:.1f} ms")
    for scene, count in (("linemod", args.num_images), ("occlusion", args.num_images * 4)):
        rate = writer_rate(scene, count, args.width, args.height)
        per_image_ms = 1e3 / rate["steady"]
        print(f"{scene:<9} {rate['images']:4d} images in {rate['seconds']:6.1f} s: steady {rate['steady']:5.1f} images/s "
              f"({per_image_ms:5.1f} ms, {per_image_ms / base:4.1f}x baseline), overall {rate['overall']:5.1f} images/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
