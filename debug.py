"""Draws a dataset's images as the generator sees them, to PNG files.

For each image: ``NNNN_loaded.png`` (as read) and ``NNNN_augmented.png``
(after the colour and 6DoF augmentation of training), with each object's 3D
bounding cube projected from its pose, optionally its 2D box, its class name
and the positive anchors of its box.

    python debug.py --out debug_images --num-images 8 --anchors linemod PATH --object-id 8
    python debug.py occlusion PATH --draw-2d-bboxes
"""

from __future__ import annotations

import argparse
import os
import sys

import cv2
import numpy as np

CUBE_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def parse_args(argv):
    parser = argparse.ArgumentParser(description="Draw loaded and augmented dataset images to PNG files.")
    sub = parser.add_subparsers(dest="dataset_type", required=True, help="dataset type")
    linemod = sub.add_parser("linemod", help="one Linemod object")
    linemod.add_argument("linemod_path", nargs="?", default=None,
                         help="Linemod_preprocessed root (default: the built-in synthetic dataset)")
    linemod.add_argument("--object-id", type=int, default=8, help="Linemod object id (default 8, driller)")
    occlusion = sub.add_parser("occlusion", help="the Occlusion objects of scene 02")
    occlusion.add_argument("occlusion_path", help="Linemod_preprocessed root holding data/02 with merged_masks")
    occlusion.add_argument("--one-class", action="store_true", help="all objects one class (ePose)")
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
    args = parser.parse_args(argv)
    if args.num_images < 1:
        parser.error(f"--num-images must be >= 1, got {args.num_images}.")
    return args


def create_generator(args):
    common = dict(
        phi=args.phi,
        shuffle=False,
        seed=args.seed,
        use_color_augmentation=not args.no_color_augmentation,
        use_6dof_augmentation=not args.no_6dof_augmentation,
    )
    if args.dataset_type == "linemod":
        from generators.linemod import LinemodGenerator

        return LinemodGenerator(args.linemod_path, args.object_id, train=True, **common)
    from generators.occlusion import OcclusionGenerator

    return OcclusionGenerator(args.occlusion_path, train=True, one_class=args.one_class,
                              points="cube" if args.one_class else "mesh", **common)


def draw_cube(image, corners_2d, color, thickness=2):
    """Draws the 12 edges of a projected cube, (8, 2) pixels, on a BGR image."""
    points = np.round(corners_2d).astype(np.int32)
    for a, b in CUBE_EDGES:
        cv2.line(image, tuple(int(v) for v in points[a]), tuple(int(v) for v in points[b]), color, thickness, cv2.LINE_AA)


def draw_box(image, box, color, thickness=1):
    x1, y1, x2, y2 = (int(round(v)) for v in box[:4])
    cv2.rectangle(image, (x1, y1), (x2, y2), color, thickness)


def draw(generator, image_rgb, annotations, camera_matrix, args):
    """The BGR drawing of one image and its annotations (original pixels)."""
    from epose.core.anchors import anchors_for_shape, assign_anchors
    from generators.augmentation import project_points

    canvas = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    if args.anchors and len(annotations["bboxes"]):
        anchors, _ = anchors_for_shape(image_rgb.shape[:2])
        positive = assign_anchors(anchors, annotations["bboxes"])["positive"]
        for box in anchors[positive]:
            draw_box(canvas, box, (255, 255, 0))
    cubes = generator.get_bbox_3d_dict()
    for k, label in enumerate(annotations["labels"]):
        label = int(label)
        if args.draw_2d_bboxes:
            draw_box(canvas, annotations["bboxes"][k], (0, 0, 255), 2)
        if not args.no_annotations:
            cube = cubes[label]
            if len(generator.class_object_ids[label]) > 1:  # a class-average cube: scale it to the instance
                cube = cube * annotations["scales"][k]
            corners = project_points(cube, annotations["rotations"][k, :3], annotations["translations"][k], camera_matrix)
            draw_cube(canvas, corners, (0, 255, 0))
        if args.draw_class_names:
            x1, y1 = (int(v) for v in annotations["bboxes"][k, :2])
            cv2.putText(canvas, generator.label_to_name(label), (x1, max(y1 - 5, 10)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def run(generator, args):
    """Writes the PNG files; returns their paths."""
    os.makedirs(args.out, exist_ok=True)
    written = []
    for i in range(min(args.num_images, generator.size())):
        image = generator.load_image(i)
        annotations = generator.load_annotations(i)
        mask = generator.load_mask(i)
        camera_matrix = generator.load_camera_matrix(i)
        rng = np.random.default_rng((args.seed, i))
        augmented, augmented_annotations = generator.random_transform_group_entry(
            image.copy(), generator.load_annotations(i), mask, camera_matrix, rng
        )
        for tag, img, ann in (("loaded", image, annotations), ("augmented", augmented, augmented_annotations)):
            path = os.path.join(args.out, f"{i:04d}_{tag}.png")
            if not cv2.imwrite(path, draw(generator, img, ann, camera_matrix, args)):
                raise OSError(f"Cannot write {path}.")
            written.append(path)
    print(f"Wrote {len(written)} images to {args.out}")
    return written


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    return run(create_generator(args), args)


if __name__ == "__main__":
    main()
