"""generators.registry: the dataset subcommands, run names, loss points, paths and generators."""

import argparse
import dataclasses

import pytest

from generators import registry
from generators.kitti import KittiGenerator
from generators.linemod import LinemodGenerator
from generators.nuscenes import NuScenesGenerator
from generators.occlusion import OcclusionGenerator
from tests._driving_fixtures import write_kitti, write_nuscenes
from tests._linemod_fixture import make_linemod

# The subcommands' flags and their defaults, as train.py and evaluate.py have always had them.
EXPECTED_DEFAULTS = {
    "linemod": {"linemod_path": None, "object_id": None},
    "nuscenes": {"version": "v1.0-mini", "train_split": "mini_train", "val_split": "mini_val",
                 "cameras": ["CAM_FRONT"], "classes": None, "min_visibility": "2", "box_visibility": "any"},
    "kitti": {"train_split": "train", "val_split": "val", "classes": None},
}
EXPECTED_OPTIONS = {
    "linemod": {"-h", "--help", "--object-id"},
    "occlusion": {"-h", "--help", "--object-ids"},
    "nuscenes": {"-h", "--help", "--version", "--train-split", "--val-split", "--cameras", "--classes",
                 "--min-visibility", "--box-visibility"},
    "kitti": {"-h", "--help", "--train-split", "--val-split", "--classes"},
    "bop": {"-h", "--help", "--split", "--test-split", "--object-ids", "--scene-ids", "--min-visibility",
            "--targets", "--models"},
}


def _parser():
    parser = argparse.ArgumentParser(prog="test")
    subcommands = registry.add_dataset_subcommands(parser, "test")
    return parser, subcommands


def _args(dataset_type, **values):
    return argparse.Namespace(dataset_type=dataset_type, **values)


def test_the_registry_knows_the_five_datasets_in_order():
    assert list(registry.DATASETS) == ["linemod", "occlusion", "nuscenes", "kitti", "bop"]
    assert registry.DATASET_USAGE == "linemod [PATH] | occlusion PATH | nuscenes DATAROOT | kitti ROOT | bop PATH"
    for name, entry in registry.DATASETS.items():
        assert entry.name == name and registry.dataset_entry(name) is entry


def test_each_subcommand_has_the_flags_and_defaults_of_train_py():
    parser, subcommands = _parser()
    assert set(subcommands.choices) == set(registry.DATASETS)
    for name, subparser in subcommands.choices.items():
        options = {option for action in subparser._actions for option in action.option_strings}
        assert options == EXPECTED_OPTIONS[name], name
    assert vars(parser.parse_args(["linemod"])) == {"dataset_type": "linemod", **EXPECTED_DEFAULTS["linemod"]}
    assert vars(parser.parse_args(["nuscenes", "/data"])) == {
        "dataset_type": "nuscenes", "nuscenes_path": "/data", **EXPECTED_DEFAULTS["nuscenes"]}
    assert vars(parser.parse_args(["kitti", "/k"])) == {
        "dataset_type": "kitti", "kitti_path": "/k", **EXPECTED_DEFAULTS["kitti"]}
    assert vars(parser.parse_args(["occlusion", "/o"])) == {"dataset_type": "occlusion", "occlusion_path": "/o",
                                                            "object_ids": None}
    args = parser.parse_args(["linemod", "/l", "--object-id", "3"])
    assert (args.linemod_path, args.object_id) == ("/l", 3)
    args = parser.parse_args(["nuscenes", "/n", "--cameras", "CAM_FRONT", "CAM_BACK", "--min-visibility", "3"])
    assert args.cameras == ["CAM_FRONT", "CAM_BACK"] and args.min_visibility == "3"


def test_occlusion_needs_its_path(capsys):
    parser, _ = _parser()
    with pytest.raises(SystemExit) as exit_:
        parser.parse_args(["occlusion"])
    assert exit_.value.code == 2 and "occlusion_path" in capsys.readouterr().err


def test_unknown_dataset_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown dataset 'coco'; the known datasets are linemod, occlusion, "
                                         "nuscenes, kitti"):
        registry.dataset_entry("coco")
    with pytest.raises(ValueError, match="unknown dataset"):
        registry.create_generator(_args("coco"), "train")


def test_run_names_follow_the_original():
    assert registry.dataset_entry("linemod").run_name(_args("linemod", object_id=8)) == "object_8"
    for name in ("occlusion", "nuscenes", "kitti"):
        assert registry.dataset_entry(name).run_name(_args(name)) == name


@pytest.mark.parametrize("name, one_class, points", [
    ("linemod", False, "mesh"), ("occlusion", False, "mesh"), ("occlusion", True, "cube"),
    ("nuscenes", False, "cube"), ("kitti", False, "cube"),
])
def test_default_loss_points(name, one_class, points):
    assert registry.dataset_entry(name).default_loss_points(_args(name, one_class=one_class)) == points


def test_default_loss_points_without_a_one_class_option():
    # debug.py has --one-class only after "occlusion PATH": args without it count as False.
    assert registry.dataset_entry("occlusion").default_loss_points(_args("occlusion")) == "mesh"


def test_fill_defaults_sets_the_driller_only_when_no_object_is_given():
    args = _args("linemod", object_id=None)
    assert registry.fill_defaults(args) == {"object_id": 8} and args.object_id == 8
    args = _args("linemod", object_id=3)
    assert registry.fill_defaults(args) == {} and args.object_id == 3
    assert registry.fill_defaults(_args("kitti")) == {}


def test_dataset_paths(tmp_path, monkeypatch):
    registry.check_dataset_path(_args("kitti", kitti_path=str(tmp_path)))
    registry.check_dataset_path(_args("linemod", linemod_path=None))  # the built-in dataset
    with pytest.raises(registry.DatasetError, match="does not exist"):
        registry.check_dataset_path(_args("kitti", kitti_path=str(tmp_path / "nowhere")))
    with pytest.raises(registry.DatasetError, match="needs its folder: occlusion PATH"):
        registry.resolve_dataset_path(_args("occlusion", occlusion_path=None))

    # Without a folder, linemod takes the built-in dataset's and records it in args.
    built_in = dataclasses.replace(registry.DATASETS["linemod"], default_path=lambda: tmp_path / "built_in")
    monkeypatch.setitem(registry.DATASETS, "linemod", built_in)
    args = _args("linemod", linemod_path=None)
    assert registry.resolve_dataset_path(args) == str(tmp_path / "built_in")
    assert args.linemod_path == str(tmp_path / "built_in")
    assert registry.dataset_entry("linemod").dataset_path(args) == str(tmp_path / "built_in")


@pytest.fixture(scope="module")
def linemod_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1, 10), num_images=6, seed=0, occlusion=True)
    return str(root)


def test_create_generator_builds_each_split(linemod_root):
    args = _args("linemod", linemod_path=linemod_root, object_id=1)
    train = registry.create_generator(args, "train", image_size=128, shuffle=False)
    test = registry.create_generator(args, "test", image_size=128, shuffle=False)
    assert isinstance(train, LinemodGenerator) and train.train and not test.train
    assert train.object_id == 1 and train.image_size == 128
    assert train.size() + test.size() == 6

    occlusion = registry.create_generator(_args("occlusion", occlusion_path=linemod_root, one_class=True), "test",
                                          image_size=128, points="cube")
    assert isinstance(occlusion, OcclusionGenerator) and occlusion.num_classes() == 1


def test_create_generator_reports_what_is_wrong(linemod_root):
    with pytest.raises(registry.DatasetError, match=r"cannot read the linemod dataset: Object id 3 .*\[1, 2, 10\]"):
        registry.create_generator(_args("linemod", linemod_path=linemod_root, object_id=3), "train")
    with pytest.raises(ValueError, match="split must be one of"):
        registry.create_generator(_args("linemod", linemod_path=linemod_root, object_id=1), "validation")


def test_driving_generators_use_their_splits_and_size_priors(tmp_path):
    kitti_args = _args("kitti", kitti_path=str(write_kitti(tmp_path / "kitti")), train_split="train",
                       val_split="val", classes=None)
    train = registry.create_generator(kitti_args, "train", image_size=128, points="cube", verbose=False)
    test = registry.create_generator(kitti_args, "test", image_size=128, points="cube", verbose=False,
                                     size_priors=train.size_priors_m)
    assert isinstance(train, KittiGenerator) and (train.split, test.split) == ("train", "val")
    assert (test.size_priors_m == train.size_priors_m).all()

    nuscenes_args = _args("nuscenes", nuscenes_path=str(write_nuscenes(tmp_path / "nuscenes")),
                          version="v1.0-mini", train_split="mini_train", val_split="mini_val",
                          cameras=["CAM_FRONT"], classes=["bus"], min_visibility="1")
    generator = registry.create_generator(nuscenes_args, "test", image_size=128, points="cube", verbose=False)
    assert isinstance(generator, NuScenesGenerator) and generator.split == "mini_val"
    assert generator.class_to_name == {0: "bus"}
