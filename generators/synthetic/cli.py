"""Synthetic Linemod / Occlusion datasets rendered with pybullet's TinyRenderer (CPU, headless).

    python -m generators.synthetic --out DIR --num-images N --seed S [--scene linemod|occlusion]
        [--layout linemod|bop] [--objects duck mug ...] [--mesh my.ply ...] [--width 640 --height 480]
        [--overwrite]

writes DIR in the Linemod_preprocessed layout, or with ``--layout bop`` in the BOP layout
(see generators.synthetic.writer). Exit codes as every script's (``epose.core.cli``): 0;
2 for bad input, with one message; 130 on Ctrl-C (nothing is left at DIR, and the next run
removes the temporary folder of a killed one).
"""

import argparse
import sys
import time

from epose.core import cli, meshes
from generators.synthetic.objects import select_objects, user_objects
from generators.synthetic.spec import LAYOUTS, OBJECTS, SCENES, DatasetSpec, SyntheticDataError, camera_for
from generators.synthetic.writer import generate_dataset


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m generators.synthetic", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="dataset folder to create")
    parser.add_argument("--num-images", type=int, default=50, help="images per object folder (linemod) or in data/02")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scene", choices=SCENES, default="linemod")
    parser.add_argument("--layout", choices=LAYOUTS, default="linemod",
                        help="linemod: data/NN/gt.yml ... (default); bop: train|test/SCENE/scene_gt.json ...")
    parser.add_argument("--objects", nargs="+", help="built-in object names or ids (default: all 8): "
                        + ", ".join(f"{o.name}={o.obj_id}" for o in OBJECTS))
    parser.add_argument("--mesh", nargs="+", help="your own .ply/.obj meshes instead of the built-in objects")
    parser.add_argument("--mesh-units", choices=sorted(meshes.MM_PER_UNIT), default="mm")
    parser.add_argument("--mesh-ids", type=int, nargs="+", help="object ids of the meshes (default 1, 2, ...)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--train-fraction", type=float, default=0.8)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    parser.add_argument("--quiet", action="store_true")
    return parser.parse_args(argv)


def spec_from_args(args: argparse.Namespace) -> DatasetSpec:
    """The DatasetSpec of parsed options (the Linemod camera rescaled to --width x --height)."""
    if args.mesh and args.objects:
        raise SyntheticDataError("Use either --objects (built-in) or --mesh (your own), not both.")
    objects = user_objects(args.mesh, args.mesh_units, args.mesh_ids) if args.mesh else select_objects(args.objects)
    return DatasetSpec(scene=args.scene, num_images=args.num_images, seed=args.seed, objects=objects,
                       width=args.width, height=args.height, camera_K=camera_for(args.width, args.height),
                       train_fraction=args.train_fraction, layout=args.layout)


def print_progress(done: int, total: int) -> None:
    """Prints progress to stderr about every 10 %."""
    if done == total or done % max(total // 10, 1) == 0:
        print(f"rendered {done}/{total} images", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """Renders a dataset; returns 0, 2 on bad input (the message names it), 130 on Ctrl-C."""
    return cli.run_command(_main, argv, prog="python -m generators.synthetic",
                           input_errors=(SyntheticDataError, meshes.MeshError))


def _main(argv) -> int:
    args = parse_args(argv)
    spec = spec_from_args(args)
    cli.check_output_folder(args.out, "--out")
    start = time.perf_counter()
    out = generate_dataset(args.out, spec, args.overwrite, None if args.quiet else print_progress)
    seconds = time.perf_counter() - start
    total = spec.total_images
    print(f"wrote {out}: {total} images in {seconds:.1f} s ({total / seconds:.1f} images/s)")
    return 0
