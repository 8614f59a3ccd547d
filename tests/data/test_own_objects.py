"""A synthetic dataset's own object names and symmetric flags win over Linemod's tables."""

import numpy as np
import yaml

from epose.core import datasets, geometry
from generators import synthetic
from generators.linemod import LinemodGenerator, read_own_objects
from generators.occlusion import OcclusionGenerator
from generators.synthetic.objects import prepare_object
from tests._linemod_fixture import make_linemod

OPTIONS = dict(image_size=128, points="cube", shuffle=False, use_6dof_augmentation=False,
               use_color_augmentation=False)


def _describe_as_synthetic(root, objects):
    """Writes the synthetic writer's description of ``objects`` (ObjectSpecs) at the dataset root."""
    spec = synthetic.DatasetSpec(objects=tuple(objects), num_images=1)
    (root / datasets.OWN_OBJECTS_FILE).write_text(yaml.safe_dump(spec.describe()), encoding="utf-8")


def test_the_writer_and_the_readers_use_one_file_name():
    assert synthetic.INFO_FILE == datasets.OWN_OBJECTS_FILE
    facts = datasets.own_objects(synthetic.DatasetSpec().describe())
    assert {i: f.name for i, f in facts.items()} == {1: "teddy", 5: "mug", 6: "bunny", 8: "lego", 9: "duck",
                                                     10: "torus", 11: "soccerball", 12: "domino"}
    assert sorted(i for i, f in facts.items() if f.symmetric) == [8, 10, 11]


def test_linemod_generator_takes_the_own_name_and_symmetry(tmp_path):
    make_linemod(str(tmp_path), object_ids=(8,), num_images=4)
    plain = LinemodGenerator(tmp_path, 8, **OPTIONS)
    assert plain.class_to_name == {0: "driller"} and not plain.is_symmetric_object(8)

    _describe_as_synthetic(tmp_path, synthetic.select_objects(["lego", "duck"]))
    own = LinemodGenerator(tmp_path, 8, **OPTIONS)
    assert own.class_to_name == {0: "lego"} and own.label_to_name(0) == "lego"
    assert own.object_models[8].name == "lego"
    assert own.is_symmetric_object(8) and own.is_symmetric_object("lego") and own.class_to_symmetric[0]
    assert own.load_annotations(0)["rotations"][0, 3] == 1.0  # the loss's ADD-S flag
    # An explicit convention still wins over the dataset's flags.
    assert not LinemodGenerator(tmp_path, 8, symmetric="bop", **OPTIONS).is_symmetric_object(8)


def test_occlusion_classes_take_the_own_names(tmp_path):
    make_linemod(str(tmp_path), object_ids=(), num_images=4, occlusion=True)
    _describe_as_synthetic(tmp_path, synthetic.OBJECTS)
    generator = OcclusionGenerator(tmp_path, **OPTIONS)
    assert list(generator.class_to_name.values()) == ["teddy", "mug", "bunny", "lego", "duck", "torus",
                                                      "soccerball", "domino"]
    assert OcclusionGenerator(tmp_path, one_class=True, **OPTIONS).class_to_name == {0: "object"}
    assert read_own_objects(tmp_path / "data") == {}


def test_the_lego_brick_looks_the_same_after_a_quarter_turn_about_its_studs(tmp_path):
    """About +y (its studs) a quarter turn leaves it in place to ADD-S (0.11 % of its 250 mm diameter, the
    vertices' nearest distance) but not to ADD (a third of it); about x it is another pose to both."""
    from scipy.spatial import cKDTree  # nearest vertices, as ADD-S

    (lego,) = synthetic.select_objects(["lego"])
    assert lego.symmetric
    vertices = prepare_object(lego, tmp_path).mesh.vertices
    tree = cKDTree(vertices)
    for axis, symmetric in ((1, True), (0, False)):
        rotation = np.zeros(3)
        rotation[axis] = np.pi / 2
        turned = vertices @ geometry.axis_angle_to_matrix(rotation).T
        add_s = tree.query(turned)[0].mean() / lego.diameter_mm
        add = np.linalg.norm(turned - vertices, axis=1).mean() / lego.diameter_mm
        assert add > 0.1  # ADD (threshold 10 % of the diameter) tells the two poses apart
        assert (add_s < 0.002) if symmetric else (add_s > 0.02), (axis, add_s)
