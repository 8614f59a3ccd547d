"""``--mixed-precision [bf16|fp16]``: the policy it chooses, and a model that trains in mixed_bfloat16 with float32
losses and outputs."""

import keras
import numpy as np
import pytest

from epose.apps.training import cli
from epose.apps.training.distribute import cpu_has_bf16, precision_policy

AMX_CPUINFO = "flags\t\t: fpu sse avx512f avx512_vnni amx_bf16 amx_tile amx_int8\n"
AVX2_CPUINFO = "flags\t\t: fpu sse avx2 fma\n"


def test_cpu_bf16_units_from_cpuinfo_flags():
    assert cpu_has_bf16(AMX_CPUINFO)
    # AVX512-BF16 without AMX: oneDNN has bf16 kernels there, but a step is no faster than in float32.
    assert not cpu_has_bf16("flags : avx512f avx512_bf16 avx512_vnni\n")
    assert not cpu_has_bf16(AVX2_CPUINFO)
    assert not cpu_has_bf16("flags : amx_bf16x\n")  # whole flags only


def test_policy_of_each_choice():
    assert precision_policy(None) == precision_policy(False) == "float32"
    assert precision_policy("bf16") == "mixed_bfloat16" and precision_policy("fp16") == "mixed_float16"
    # A bare --mixed-precision: float16 on a GPU, bfloat16 on a CPU with AMX, float32 on other CPUs,
    # where float16 has no units at all.
    assert precision_policy("auto", has_gpu=True, has_bf16_cpu=True) == "mixed_float16"
    assert precision_policy("auto", has_gpu=True, has_bf16_cpu=False) == "mixed_float16"
    assert precision_policy("auto", has_gpu=False, has_bf16_cpu=True) == "mixed_bfloat16"
    assert precision_policy(True, has_gpu=False, has_bf16_cpu=False) == "float32"
    with pytest.raises(ValueError, match="must be one of"):
        precision_policy("int8")


def test_a_bare_flag_on_a_cpu_without_amx_says_why_it_trains_in_float32(monkeypatch, capsys):
    from epose.apps.training import distribute

    monkeypatch.setattr(distribute, "cpu_has_bf16", lambda cpuinfo=None: False)
    monkeypatch.setattr(distribute.tf.config, "list_physical_devices", lambda kind=None: [])
    try:
        assert distribute.set_precision("auto") == "float32"
        assert keras.mixed_precision.global_policy().name == "float32"
        said = capsys.readouterr().out
        assert "no bfloat16 matrix units (AMX)" in said and "--mixed-precision bf16 or fp16 forces one" in said
        # Asked for by name, a type is used whatever the CPU, and nothing is said.
        assert distribute.set_precision("bf16") == "mixed_bfloat16"
        assert capsys.readouterr().out == ""
    finally:
        keras.mixed_precision.set_global_policy("float32")


def test_cli_flag(tmp_path, capsys):
    assert cli.parse_args(["linemod", str(tmp_path)]).mixed_precision is None
    # A bare flag before the dataset subcommand does not take the subcommand for its value.
    assert cli.parse_args(["--mixed-precision", "linemod", str(tmp_path)]).mixed_precision == "auto"
    assert cli.parse_args(["--mixed-precision", "--seed", "1", "linemod", str(tmp_path)]).mixed_precision == "auto"
    assert cli.parse_args(["--mixed-precision", "bf16", "linemod", str(tmp_path)]).mixed_precision == "bf16"
    assert cli.parse_args(["--mixed-precision=fp16", "linemod", str(tmp_path)]).mixed_precision == "fp16"
    with pytest.raises(SystemExit):
        cli.parse_args(["--mixed-precision", "fp8", "linemod", str(tmp_path)])
    assert "invalid choice: 'fp8'" in capsys.readouterr().err


@pytest.mark.slow
def test_bfloat16_training_keeps_float32_losses_and_outputs():
    import efficientpose as ep
    from tests._inference_fixture import tiny_inputs

    keras.mixed_precision.set_global_policy("mixed_bfloat16")
    try:
        model = ep.build_efficientpose(0, 2, input_size=128, score_threshold=0.0, scale_subnet=True)
    finally:
        keras.mixed_precision.set_global_policy("float32")
    assert model.training.get_layer("box_net").compute_dtype == "bfloat16"
    assert [o.dtype for o in model.training.outputs] == ["float32"] * 3
    image, camera = tiny_inputs(0)
    result = model.predict_detections(image, camera)
    assert result["translations"].dtype == np.float32 and result["labels"].dtype == np.int32
    # The dtype flow of a step (the project's losses are checked by benchmark.py train --precisions bf16).
    targets = [np.zeros((2, *o.shape[1:]), np.float32) for o in model.training.outputs]
    model.training.compile(optimizer=keras.optimizers.Adam(1e-4), loss=["mse"] * 3)
    losses = model.training.train_on_batch([image, camera], targets)
    assert np.all(np.isfinite(losses))
    assert type(model.training.optimizer).__name__ == "Adam"  # no loss scaling in bfloat16
