"""The recipe for training from random weights on the built-in synthetic data.

The original's settings (512 px, batch 1, Adam 1e-4 on a plateau schedule,
frozen BatchNorm) assume ImageNet weights and a GPU; from random weights on
a CPU they learn no pose in hours. When ``train.py linemod`` is given no
dataset folder, the options a user did not give take these values instead
(``python benchmark.py learning`` measures what they reach); with a dataset
folder the original's defaults stay.
"""

from __future__ import annotations

# Option values by argparse destination; options given on the command line win.
BUILT_IN_RECIPE = {
    "image_size": 256,  # a multiple of 128; the object still covers ~40 px at Linemod distances
    "batch_size": 4,
    "lr": 1e-3,
    "lr_schedule": "cosine",
    # From random weights a frozen BatchNorm layer is a fixed identity, which
    # leaves the backbone without any normalisation.
    "no_freeze_bn": True,
    "no_color_augmentation": True,
    "epochs": 60,  # about the learning benchmark's default budget on a CPU (docs/RESULTS.md)
    # The continuous 6D rotation form: axis-angle jumps at pi, which a network
    # trained from random weights has to straddle for half of the rotations.
    "rotation": "6d",
    # The rotation's point loss at the true translation, the translation apart: in the original's
    # joint loss the rotation gets no useful gradient while the translation is still far off.
    "pose_loss": "disentangled",
    # The in-plane turn of the 6DoF augmentation within +-30 degrees, the roll range of the
    # built-in data, instead of the original's full circle; and the rotation term of the pose
    # loss weighed 10 times against the translation's, which otherwise takes most of the gradient
    # on the layers the heads share. Each alone left the rotation at chance, both together
    # learned it (docs/RESULTS.md).
    "rotation_augmentation": 30.0,
    "rotation_weight": 10.0,
    # The 8 corners of the object's bounding cube in the point loss (ePose), not the original's mesh
    # points: with them the rotation learns sooner from random weights (docs/RESULTS.md), and a
    # user's own object needs only its size, not a mesh.
    "loss_points": "cube",
    # The bunny, an asymmetric shape: the built-in object in the driller's slot (8),
    # a 2x2 lego brick, looks the same after a quarter turn about its studs, so its
    # pose is defined only up to that turn (it is scored with ADD-S).
    "object_id": 6,
}
# Options of the dataset subcommand (not of the top-level parser): left out of recipe_flags.
SUBCOMMAND_OPTIONS = ("object_id",)
# The recipe before the in-plane turn was narrowed and the rotation weighed (the full circle,
# weight 1): the options it left at their defaults. ``benchmark.py learning --recipe
# full_circle`` repeats the figures measured with it.
FULL_CIRCLE_DEFAULTS = ("rotation_augmentation", "rotation_weight")
# Share of all steps spent in the linear warm-up of the cosine schedule.
WARMUP_FRACTION = 0.05


def given_options(parser, argv) -> set:
    """Destinations of the options that ``argv`` names (``--lr 1e-3`` or ``--lr=1e-3``)."""
    given = set()
    for action in parser._actions:
        for option in action.option_strings:
            if any(token == option or token.startswith(option + "=") for token in argv):
                given.add(action.dest)
    return given


# Recipe values that hold only beside another option's value: the rotation weight is a factor of
# the disentangled loss's terms, which a given ``--pose-loss joint`` does not have.
REQUIRES = {"rotation_weight": ("pose_loss", "disentangled")}


def recipe_values(given) -> dict:
    """The recipe's values of the options not in ``given`` ({destination: the value given}).

    A value of ``REQUIRES`` is left out when the option it needs was given another value.
    """
    values = {name: value for name, value in BUILT_IN_RECIPE.items() if name not in given}
    for name, (other, needed) in REQUIRES.items():
        if other in given and given[other] != needed:
            values.pop(name, None)
    return values


def apply_recipe(args, given) -> dict:
    """Sets the recipe's values (``recipe_values``) on ``args`` for the options not in ``given``
    (destinations); returns what it set."""
    applied = recipe_values({name: getattr(args, name, None) for name in given})
    for name, value in applied.items():
        setattr(args, name, value)
    return applied


def warmup_steps(epochs, steps) -> int:
    """Warm-up steps of a run of ``epochs`` x ``steps``: ``WARMUP_FRACTION`` of them, at least 1."""
    return max(1, int(WARMUP_FRACTION * epochs * steps))


def recipe_flags(exclude=("epochs",), given=None) -> list:
    """The recipe as ``train.py`` flags before the dataset subcommand, without the options in
    ``exclude`` (and the warm-up, which depends on the run's length); with ``given``
    ({destination: value}), the ``recipe_values`` beside those options instead of the whole recipe."""
    flags = []
    for name, value in recipe_values(given or {}).items():
        option = "--" + name.replace("_", "-")
        if name in exclude or name in SUBCOMMAND_OPTIONS:
            continue
        flags += [option] if value is True else [option, str(value)]
    return flags
