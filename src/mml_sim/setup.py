import os
import sys

# the `ros2 run` launchers (one helper for both packages, in src/)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from mml_launchers import launchers  # noqa: E402

from setuptools import Extension, find_packages, setup

package_name = "mml_sim"
LAUNCHERS = {
    "swimmer": "mml_sim.swimmer_node",
    "recorder": "mml_sim.recording.recorder",
    "sweep": "mml_sim.studies.sweep",
    "reproduce": "mml_sim.studies.reproduce",
    "bag": "mml_sim.recording.bag",
    "optimize": "mml_sim.studies.optimize",
    "study": "mml_sim.studies.study_cli",
}


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # the compiled step of the Radau IIA core (plain C99 and the Python C
    # API; no numpy headers).  It is required: the numpy reference remains
    # in the code, but the speed targets are measured with this.  Complex
    # products and quotients without C99's inf/nan recovery
    # (-fcx-limited-range): the chain's numbers are finite and far from
    # overflow, and the library calls of the full rules cost ~10 % of a step.
    ext_modules=[Extension("mml_sim.model._kernel", ["mml_sim/model/_kernel.c"],
                           extra_compile_args=["-O2", "-std=c99", "-fcx-limited-range"])],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # ros2 run looks for <prefix>/lib/<package>/<executable>
        ("lib/" + package_name, launchers(package_name, LAUNCHERS)),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="mml team",
    maintainer_email="mml@example.org",
    description="Magneto-elastic micro-swimmer simulator, recorder and paper tools",
    license="Apache-2.0",
    tests_require=["pytest"],  # colcon test runs pytest only when this is declared
    entry_points={
        "console_scripts": [
            "mml-swimmer = mml_sim.swimmer_node:main",
            "mml-recorder = mml_sim.recording.recorder:main",
            "mml-sweep = mml_sim.studies.sweep:main",
            "mml-reproduce = mml_sim.studies.reproduce:main",
            "mml-bag = mml_sim.recording.bag:main",
            "mml-optimize = mml_sim.studies.optimize:main",
            "mml-study = mml_sim.studies.study_cli:main",
        ],
    },
)
