"""Draws a dataset's images as the generator sees them, to PNG files.

For each image: ``NNNN_loaded.png`` (as read) and ``NNNN_augmented.png``
(after the colour and 6DoF augmentation of training), with each object's 3D
bounding cube projected from its pose, optionally its 2D box, its class name
and the positive anchors of its box. The datasets and their arguments are
those of ``train.py`` (``generators.registry``).

    python debug.py --out debug_images --num-images 8 --anchors linemod PATH --object-id 8
    python debug.py occlusion PATH --draw-2d-bboxes

Options may come before or after the dataset subcommand. An image that
cannot be read is skipped with a warning that counts it, and the next
readable one is drawn. Exit codes (``epose.core.cli``): 0; 2 for bad input
(one message on stderr, also for an ``--out`` that cannot be written or a
split of which no image can be read); 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import sys

import cv2
import numpy as np

from epose.apps.cli_contract import run_cli
from epose.core import cli, geometry
from epose.core.anchors import anchors_for_shape, assign_anchors
from epose.core.drawing import draw_box, draw_label, draw_posed_cube
from generators import registry

CUBE_COLOR, BOX_COLOR, ANCHOR_COLOR, LABEL_COLOR = (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 255, 255)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="debug.py",
                                     description="Draw loaded and augmented dataset images to PNG files.")
    subcommands = registry.add_dataset_subcommands(parser, "debug.py")
    for name, subparser in subcommands.choices.items():
        if registry.dataset_entry(name).one_class:  # debug.py takes --one-class after the dataset path
            subparser.add_argument("--one-class", action="store_true", help="all objects one class (ePose)")
    parser.add_argument("--out", default="debug_images", help="output folder for the PNG files")
    parser.add_argument("--num-images", type=int, default=10, help="images to draw (default 10)")
    parser.add_argument("--phi", type=int, default=0, choices=range(7))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--anchors", action="store_true", help="draw the positive anchors")
    parser.add_argument("--no-annotations", action="store_true", help="do not draw cubes")
    parser.add_argument("--draw-class-names", action="store_true")
    parser.add_argument("--draw-2d-bboxes", action="store_true")
    parser.add_argument("--no-color-augmentation", action="store_true")
    parser.add_argument("--no-6dof-augmentation", action="store_true")
    return cli.share_options(parser)


def parse_args(argv) -> argparse.Namespace:
    """The checked arguments; argparse exits with code 2 on a bad option."""
    parser = build_parser()
    args = cli.parse_args(parser, argv)
    if args.dataset_type is None:
        parser.error(f"choose a dataset: {registry.DATASET_USAGE}")
    if args.num_images < 1:
        parser.error(f"--num-images must be >= 1, got {args.num_images}")
    registry.fill_defaults(args)
    return args


def create_generator(args):
    """The training split, in order, with the augmentation the flags leave on."""
    return registry.create_generator(
        args, "train", phi=args.phi, shuffle=False, seed=args.seed,
        points=registry.dataset_entry(args.dataset_type).default_loss_points(args),
        use_color_augmentation=not args.no_color_augmentation,
        use_6dof_augmentation=not args.no_6dof_augmentation)


def draw(generator, image_rgb, annotations, camera_matrix, args):
    """The BGR drawing of one image and its annotations (original pixels)."""
    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    if args.anchors and len(annotations["bboxes"]):
        anchors, _ = anchors_for_shape(image_rgb.shape[:2])
        for box in anchors[assign_anchors(anchors, annotations["bboxes"])["positive"]]:
            draw_box(canvas, box, ANCHOR_COLOR)
    cubes = generator.get_bbox_3d_dict()
    for k, label in enumerate(annotations["labels"]):
        label = int(label)
        box = annotations["bboxes"][k]
        if args.draw_2d_bboxes:
            draw_box(canvas, box, BOX_COLOR, 2)
        if not args.no_annotations:
            cube = cubes[label]
            if len(generator.class_object_ids[label]) > 1:  # a class-average cube: scale it to the instance
                cube = cube * annotations["scales"][k]
            rotation = geometry.axis_angle_to_matrix(annotations["rotations"][k, :3])
            draw_posed_cube(canvas, cube, rotation, annotations["translations"][k], camera_matrix, CUBE_COLOR)
        if args.draw_class_names:
            draw_label(canvas, generator.label_to_name(label), (box[0], box[1] - 5), LABEL_COLOR)
    return canvas


def readable_images(generator, count):
    """(index, image, mask) of the first ``count`` readable images, in order.

    An image that cannot be read is skipped with the generator's warning and
    counted in ``generator.unreadable`` (``load_readable_group``); raises
    ``OSError`` only when none can be read.
    """
    index = 0
    for _ in range(min(count, generator.size())):
        (image,), (mask,), (used,) = generator.load_readable_group([index])
        if used < index:  # wrapped around: none after ``index`` can be read
            return
        yield used, image, mask
        index = used + 1
        if index == generator.size():
            return


def run(generator, args):
    """Writes the PNG files; returns their paths."""
    os.makedirs(args.out, exist_ok=True)
    written = []
    for i, image, mask in readable_images(generator, args.num_images):
        annotations = generator.load_annotations(i)
        camera_matrix = generator.load_camera_matrix(i)
        rng = np.random.default_rng((args.seed, i))
        augmented, augmented_annotations = generator.random_transform_group_entry(
            image.copy(), generator.load_annotations(i), mask, camera_matrix, rng
        )
        for tag, img, ann in (("loaded", image, annotations), ("augmented", augmented, augmented_annotations)):
            path = os.path.join(args.out, f"{i:04d}_{tag}.png")
            if not cv2.imwrite(path, draw(generator, img, ann, camera_matrix, args)):
                raise OSError(f"cannot write {path} (is --out {args.out!r} a writable folder?)")
            written.append(path)
    skipped = f"; skipped {len(generator.unreadable)} unreadable images" if generator.unreadable else ""
    print(f"Wrote {len(written)} images to {args.out}{skipped}")
    return written


def _main(argv) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    cli.check_output_folder(args.out, "--out")
    run(create_generator(args), args)
    return cli.EXIT_OK


def main(argv=None) -> int:
    """Entry point of ``debug.py``; returns the exit code (0, 2 for bad input, 130 on Ctrl-C)."""
    return run_cli(_main, argv, prog="debug.py")


if __name__ == "__main__":
    sys.exit(main())
