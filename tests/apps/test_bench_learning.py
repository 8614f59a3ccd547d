"""The learning benchmark's pieces that need no training: its plot, its figures, its options."""

import itertools
import math

import cv2
import pytest

from benchmarks import bench_learning


class _Clock:
    steps, train_s = 120, 90.0
    # A model without a size: the Clock logs None for its size figures.
    curve = [[40, 0.0, 0.5, None, math.nan, None, None, None], [80, 0.05, 1.0, 90.0, 100.0, None, None, None],
             [120, 0.125, 1.5, 30.51234, 20.25, None, None, None]]


def test_figures_take_the_last_evaluation_and_drop_undefined_values():
    logs = {"ADD(-S)": 0.125, "ADD": 0.125, "ADD-S": 0.5, "mAP": 0.75, "mean_translation_error": 31.5,
            "mean_rotation_error": math.nan}
    figures = bench_learning._figures(logs, _Clock(), minutes=2.0)
    assert figures["ADD(-S)"] == 0.125 and figures["ADD-S"] == 0.5 and figures["translation_error_mm"] == 31.5
    assert figures["rotation_error_deg"] is None  # NaN (no detection) is not a figure
    assert figures["curve"] == [[40, 0.0], [80, 0.05], [120, 0.125]] and figures["minutes"] == 1.5
    assert figures["steps"] == 120 and figures["budget_minutes"] == 2.0
    assert figures["curve_rotation_error_deg"] == [None, 90.0, 30.512]  # as logged, rounded
    assert figures["curve_translation_error_mm"] == [None, 100.0, 20.25]


def test_figures_carry_the_median_volume_ratios_beside_the_means():
    logs = {"ADD(-S)": 0.0, "mean_volume_ratio_asymmetric": 0.81, "median_volume_ratio_asymmetric": 0.04,
            "mean_volume_ratio_symmetric": 0.98, "median_volume_ratio_symmetric": 0.97}
    figures = bench_learning._figures(logs, _Clock(), minutes=2.0)
    assert figures["volume_ratio_asymmetric"] == 0.81 and figures["volume_ratio_asymmetric_median"] == 0.04
    assert figures["volume_ratio_symmetric_median"] == 0.97
    # A run without a scale subnet has neither.
    plain = bench_learning._figures({"ADD(-S)": 0.0}, _Clock(), minutes=2.0)
    assert plain["volume_ratio_symmetric_median"] is None and plain["volume_ratio_asymmetric_median"] is None


def test_plot_writes_a_real_png_of_the_curves(tmp_path):
    figures = bench_learning._figures({"ADD(-S)": 0.125}, _Clock(), minutes=2.0)
    path = tmp_path / "learning.png"
    bench_learning.plot({"base": figures, "cube": dict(figures, curve=[[40, 0.25]])}, path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape == (400, 700, 3)
    assert len({tuple(pixel) for pixel in image.reshape(-1, 3)[::97]}) > 3  # not a blank canvas


class _SizeClock:
    steps, train_s = 160, 90.0
    curve = [[80, 0.0, 0.5, 120.0, 150.0, 55.1, 1.13, 0.78], [160, 0.0, 1.0, 125.0, 110.0, 61.7, 4.4e-5, math.nan]]


def test_figures_carry_the_size_at_each_evaluation_and_the_volume_plot_draws_them(tmp_path):
    figures = bench_learning._figures({"ADD(-S)": 0.0}, _SizeClock(), minutes=2.0)
    assert figures["curve_size_error_percent"] == [55.1, 61.7]
    assert figures["curve_volume_ratio_asymmetric_median"] == [1.13, 4.4e-5]
    assert figures["curve_volume_ratio_symmetric_median"] == [0.78, None]  # NaN: no symmetric instance matched
    # Points of a run without a size give None.
    assert bench_learning._figures({"ADD(-S)": 0.0}, _Clock(), minutes=2.0)["curve_size_error_percent"] == [None] * 3
    plain = bench_learning._figures({"ADD(-S)": 0.0}, _Clock(), minutes=2.0)
    results = {"scale_linear": dict(figures, data="occlusion"), "base": plain, "old": {"curve": [[40, 0.0]]}}
    assert bench_learning.volume_ratio_curves(results) == {
        "scale_linear, asymmetric": [[80, 1.13], [160, 4.4e-5]], "scale_linear, symmetric": [[80, 0.78]]}
    path = bench_learning.plot_volume_ratios(results, tmp_path / "learning_volume_ratio.png")
    image = cv2.imread(str(path))
    assert image is not None and image.shape == (400, 700, 3)
    assert len({tuple(pixel) for pixel in image.reshape(-1, 3)[::97]}) > 3
    # Nothing is written where no variant learns the size.
    assert bench_learning.plot_volume_ratios({"base": plain}, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_the_plot_names_the_data_its_variants_trained_on():
    bunny, scene = {"curve": [], "data": "linemod"}, {"curve": [], "data": "occlusion"}
    assert bench_learning.plot_title({"base": bunny, "old": {"curve": []}}).endswith("the synthetic bunny")
    assert bench_learning.plot_title({"scale_linear": scene}).endswith("the synthetic Occlusion scene")
    assert bench_learning.plot_title({"base": bunny, "scale_linear": scene}).endswith("on synthetic data")


def test_options_default_to_the_base_variant_and_refuse_a_zero_budget(capsys):
    args = bench_learning.parse_args([])
    assert args.minutes == 30.0 and args.variant is None and not args.full
    assert bench_learning.parse_args(["--variant", "cube", "--variant", "scale"]).variant == ["cube", "scale"]
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--minutes", "0"])
    assert "--minutes must be > 0" in capsys.readouterr().err
    assert args.steps is None and bench_learning.parse_args(["--steps", "4000"]).steps == 4000
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--steps", "0"])
    assert "--steps must be >= 1" in capsys.readouterr().err
    assert bench_learning.protocol_of(args) == dict(bench_learning.PROTOCOLS["cpu"], name="cpu")
    larger = bench_learning.protocol_of(bench_learning.parse_args(["--image-size", "384", "--images", "1200"]))
    assert larger["image_size"] == 384 and larger["num_images"] == 1200 and larger["batch_size"] == 4
    assert bench_learning.protocol_of(bench_learning.parse_args(["--full"]))["image_size"] == 512
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--image-size", "300"])
    assert "--image-size must be a multiple of 128 (for example 384), got 300" in capsys.readouterr().err
    # Another batch size reaches train.py's command and the epoch's length (one pass, at most 200 steps).
    small = bench_learning.protocol_of(bench_learning.parse_args(["--batch-size", "2"]))
    assert small["batch_size"] == 2 and small["image_size"] == 256
    argv = bench_learning._argv(bench_learning.VARIANTS["base"], small, "/d", 0, 1, 1, "/r")
    assert argv[argv.index("--batch-size") + 1] == "2"
    assert bench_learning.schedule(bench_learning.VARIANTS["base"], 800, 2, 3000) == (15, 200)
    assert bench_learning.schedule(bench_learning.VARIANTS["base"], 800, 8, 3000) == (30, 100)
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--batch-size", "0"])
    assert "--batch-size must be >= 1, got 0" in capsys.readouterr().err
    # A step larger than the training split is refused before any data are rendered.
    assert bench_learning.training_images_of(small, bench_learning.VARIANTS["base"]) == 800
    assert bench_learning.training_images_of(small, bench_learning.VARIANTS["scale_linear"]) == 320
    assert bench_learning.training_images_of(small, bench_learning.VARIANTS["memorize"]) == bench_learning.MEMORIZE_IMAGES
    more = bench_learning.protocol_of(bench_learning.parse_args(["--images", "4200"]))
    assert bench_learning.training_images_of(more, bench_learning.VARIANTS["base"]) == 4000
    assert bench_learning.parse_args(["--batch-size", "800"]).batch_size == 800
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--batch-size", "400", "--variant", "base", "--variant", "scale_linear"])
    assert "--batch-size 400 is more than the 320 training images" in capsys.readouterr().err


def test_an_output_that_cannot_be_written_is_refused_before_any_run(tmp_path):
    from epose.core.cli import InputError

    a_file = tmp_path / "a_file"
    a_file.write_text("keep")
    with pytest.raises(InputError, match="--out .*a_file is a file"):
        bench_learning.parse_args(["--out", str(a_file)])
    (tmp_path / "out" / "learning.json").mkdir(parents=True)  # the results file taken by a folder
    with pytest.raises(InputError, match="learning.json is a folder"):
        bench_learning.parse_args(["--out", str(tmp_path / "out")])
    assert a_file.read_text() == "keep"


def test_the_clean_scene_renders_the_bunny_alone(tmp_path):
    from generators import synthetic

    path = bench_learning.dataset(tmp_path, dict(num_images=2), seed=0, kind="clean")
    assert path.name == "linemod_bunny_clean_2_seed0"
    params = synthetic.read_info(path)["params"]
    assert params["max_distractors"] == 0 and params["truncation_probability"] == 0.0
    # The other settings are the base scene's, so that the clutter is the one difference.
    base = synthetic.SceneParams()
    assert {key: value for key, value in params.items() if key not in bench_learning.CLEAN_SCENE} == {
        key: list(value) if isinstance(value, tuple) else value
        for key, value in vars(base).items() if key not in bench_learning.CLEAN_SCENE}


def test_each_variant_is_a_train_py_command_on_its_dataset(tmp_path):
    from epose.apps.training import cli

    for (name, variant), recipe in itertools.product(bench_learning.VARIANTS.items(), bench_learning.RECIPES):
        argv = bench_learning._argv(variant, bench_learning.PROTOCOLS["cpu"], tmp_path, 0, 3, 10, "/runs/x",
                                    recipe=recipe)
        args = cli.parse_args(argv)  # every flag is one train.py knows, in a combination it accepts
        assert args.epochs == 3 and args.steps == 10 and args.image_size == variant.get("image_size", 256), name
        if variant.get("data") == "occlusion":
            assert args.dataset_type == "occlusion" and args.one_class and args.scale_subnet, name
        else:
            assert (args.dataset_type, args.object_id) == ("linemod", bench_learning.OBJECT[1]), name
    swapped = cli.build_parser().parse_args(bench_learning._argv(
        bench_learning.VARIANTS["swapped"], bench_learning.PROTOCOLS["cpu"], "/d", 0, 1, 1, "/r"))
    assert (swapped.loss_points, swapped.loss_model_from) == ("cube", bench_learning.PARTNER[1])
    no_symmetric = cli.build_parser().parse_args(bench_learning._argv(
        bench_learning.VARIANTS["no_symmetric"], bench_learning.PROTOCOLS["cpu"], "/d", 0, 1, 1, "/r"))
    assert 10 not in no_symmetric.object_ids and 11 not in no_symmetric.object_ids


def test_the_recipes_differ_in_the_in_plane_turn_and_the_rotation_weight_only(tmp_path):
    from epose.apps.training import cli

    def parsed(name, recipe):
        return vars(cli.parse_args(bench_learning._argv(bench_learning.VARIANTS[name], bench_learning.PROTOCOLS["cpu"],
                                                        tmp_path, 0, 1, 1, "/r", recipe=recipe)))

    current, full_circle = parsed("base", "current"), parsed("base", "full_circle")
    assert (current["rotation_augmentation"], current["rotation_weight"]) == (30.0, 10.0)
    assert (full_circle["rotation_augmentation"], full_circle["rotation_weight"]) == (None, 1.0)
    assert {k for k in current if current[k] != full_circle[k]} == {"rotation_augmentation", "rotation_weight"}
    # base trains with the recipe's cube corners, as train.py does on the built-in data; mesh is it with
    # the original's mesh points, and differs from it in nothing else.
    mesh = parsed("mesh", "current")
    assert current["loss_points"] == parsed("cube", "current")["loss_points"] == "cube"
    assert {k for k in current if current[k] != mesh[k]} == {"loss_points"}
    # The variant's rate overrides the recipe's, and nothing else changes.
    fast = parsed("lr_2e-3", "current")
    assert (current["lr"], fast["lr"]) == (1e-3, 2e-3)
    assert {k for k in current if current[k] != fast[k]} == {"lr"}
    # The rotation term weighed 3 instead of the recipe's 10, nothing else.
    balanced = parsed("rotation_weight_3", "current")
    assert balanced["rotation_weight"] == 3.0
    assert {k for k in current if current[k] != balanced[k]} == {"rotation_weight"}
    # The pose loss weighed a quarter of the original's 0.02 against the detection terms, nothing else.
    lighter = parsed("transformation_weight_0.005", "current")
    assert (current["transformation_weight"], lighter["transformation_weight"]) == (0.02, 0.005)
    assert {k for k in current if current[k] != lighter[k]} == {"transformation_weight"}
    # Windows of the 512 px input at the protocol's 256 px: the input size and the window, nothing else.
    windows = parsed("crop_512", "current")
    assert (windows["image_size"], windows["train_crop"]) == (512, 256) and current["train_crop"] is None
    assert {k for k in current if current[k] != windows[k]} == {"image_size", "train_crop"}
    # A variant's own value wins over the recipe's, and no flag is given twice.
    argv = bench_learning._argv(bench_learning.VARIANTS["rotation_30"], bench_learning.PROTOCOLS["cpu"], "/d", 0, 1, 1,
                                "/r")
    assert argv.count("--rotation-augmentation") == 1
    narrow = bench_learning.recipe_argv(bench_learning.VARIANTS["rotation_30"])
    assert "--rotation-augmentation" not in narrow and "--rotation-weight" in narrow
    # The joint loss has no rotation term to weigh; the original's optimisation takes none of the recipe.
    assert "--rotation-weight" not in bench_learning.recipe_argv(bench_learning.VARIANTS["joint"])
    assert bench_learning.recipe_argv(bench_learning.VARIANTS["original"]) == []


def test_the_swapped_view_shares_the_images_and_adds_the_partners_model(tmp_path):
    from epose.core import meshes
    from generators import synthetic
    from generators.linemod import LinemodGenerator

    data = tmp_path / "bunny"
    spec = synthetic.DatasetSpec(scene="linemod", objects=synthetic.select_objects(["bunny"]), num_images=3,
                                 width=96, height=72, camera_K=synthetic.camera_for(96, 72))
    synthetic.generate_dataset(data, spec)
    view = bench_learning.with_partner_model(data, tmp_path)
    assert (view / "data" / "06" / "rgb").resolve() == (data / "data" / "06" / "rgb").resolve()
    infos = meshes.read_models_info(view / "models" / "models_info.yml")
    assert sorted(infos) == [6, 9]
    generator = LinemodGenerator(view, 6, train=True, points="cube", loss_model_from=9)
    duck_cube = generator.object_models[9].cube
    assert (generator.get_all_3d_model_points_array_for_loss()[0] == duck_cube.astype("float32")).all()
    assert bench_learning.with_partner_model(data, tmp_path) == view  # made once


def test_the_memorize_view_scores_the_training_images_themselves(tmp_path):
    from generators import synthetic
    from generators.linemod import LinemodGenerator

    data = tmp_path / "bunny"
    spec = synthetic.DatasetSpec(scene="linemod", objects=synthetic.select_objects(["bunny"]), num_images=5,
                                 width=96, height=72, camera_K=synthetic.camera_for(96, 72))
    synthetic.generate_dataset(data, spec)
    first = (data / "data" / "06" / "train.txt").read_text().split()[:2]
    view = bench_learning.first_images_view(data, tmp_path, 2)
    assert (view / "data" / "06" / "rgb").resolve() == (data / "data" / "06" / "rgb").resolve()
    train = LinemodGenerator(view, 6, train=True)
    test = LinemodGenerator(view, 6, train=False)
    assert [e.image_id for e in train.examples] == [e.image_id for e in test.examples] == [int(i) for i in first]
    assert bench_learning.first_images_view(data, tmp_path, 2) == view  # made once
    variant = bench_learning.VARIANTS["memorize"]
    assert variant["data"] == "memorize" and "--no-6dof-augmentation" in variant["flags"]


def test_more_images_keep_the_held_out_count_and_the_default_keeps_the_dataset():
    cpu = bench_learning.PROTOCOLS["cpu"]
    assert bench_learning.with_images(cpu, None) is cpu and bench_learning.with_images(cpu, 1000) is cpu
    more = bench_learning.with_images(cpu, 4200)
    assert more["num_images"] == 4200
    assert round((1 - more["train_fraction"]) * 4200) == bench_learning.held_out_images(cpu) == 200
    with pytest.raises(SystemExit):
        bench_learning.parse_args(["--images", "200"])


def test_an_epoch_is_one_pass_over_the_training_images_and_at_most_200_steps():
    base, memorize = bench_learning.VARIANTS["base"], bench_learning.VARIANTS["memorize"]
    assert bench_learning.schedule(base, 800, 4, 3200) == (16, 200)
    assert bench_learning.schedule(base, 4000, 4, 3200) == (16, 200)  # --images 4200: the same schedule
    assert bench_learning.schedule(base, 320, 4, 3000) == (38, 80)  # the Occlusion scene's 320 images
    assert bench_learning.schedule(base, 800, 4, 10) == (1, 200)  # at least one epoch
    assert bench_learning.schedule(memorize, 16, 4, 3200) == (14, 50)  # a variant's own length
