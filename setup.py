"""Installable package of ePose for Keras 3."""

from setuptools import find_packages, setup

setup(
    name="epose-keras",
    version="0.1.0",
    description=(
        "EfficientPose / ePose 6D object pose estimation from one RGB image, "
        "ported to TensorFlow 2 and Keras 3, loading the original weights."
    ),
    long_description=open("README.md", encoding="utf-8").read(),
    long_description_content_type="text/markdown",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["epose", "epose.*", "efficientpose", "efficientpose.*", "generators", "generators.*", "eval", "eval.*"]),
    py_modules=["train", "inference", "evaluate", "benchmark", "debug"],
    install_requires=[
        # tensorflow-cpu is enough; a GPU install of tensorflow satisfies the same API.
        "tensorflow-cpu>=2.16; platform_machine == 'x86_64'",
        "tensorflow>=2.16; platform_machine != 'x86_64'",
        "keras>=3.0",
        "numpy>=1.23",
        "h5py>=3.0",
        "scipy>=1.9",
        # Exact nearest neighbours of ADD-S: about 1.4x scipy's cKDTree per query, on all cores.
        "pykdtree>=1.3",
        "opencv-python-headless>=4.6",
        "plyfile>=0.9",
        "pyyaml>=6.0",
        "tqdm>=4.60",
        # Every training run writes its curves and drawn poses for TensorBoard (RUN/logs).
        "tensorboard>=2.16",
        # The charts of evaluate.py --plot and the benchmarks (Agg canvas, no display;
        # 3.7 for legends placed outside the axes).
        "matplotlib>=3.7",
        # Renders the built-in synthetic Linemod dataset (TinyRenderer, headless, CPU);
        # its pybullet_data package ships the textured meshes.
        "pybullet>=3.2",
    ],
    extras_require={
        "test": ["pytest>=7", "import-linter>=2.1"],
        # python -m efficientpose.export --format onnx, and ONNX Runtime in ExportedModel.
        "export": ["onnx>=1.16", "onnxruntime>=1.17", "tf2onnx>=1.16"],
        # --format openvino (its IR in ExportedModel) and its int8 quantization (NNCF).
        "openvino": ["openvino>=2024.0", "nncf>=2.12"],
    },
    classifiers=[
        "Programming Language :: Python :: 3",
        "Topic :: Scientific/Engineering :: Artificial Intelligence",
    ],
)
