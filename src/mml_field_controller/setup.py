import os
import sys

# the `ros2 run` launchers (one helper for both packages, in src/)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from mml_launchers import launchers  # noqa: E402

from setuptools import find_packages, setup

package_name = "mml_field_controller"
LAUNCHERS = {
    "field_generator": "mml_field_controller.field_generator_node",
    "controller": "mml_field_controller.controller_node",
    "demo": "mml_field_controller.demo",
    "coils": "mml_field_controller.coilsys",
    "wait": "mml_field_controller.client",
}


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("lib/" + package_name, launchers(package_name, LAUNCHERS)),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mml team",
    maintainer_email="mml@example.org",
    description="Field generator and closed-loop controller of the mml rig",
    license="Apache-2.0",
    tests_require=["pytest"],  # colcon test runs pytest only when this is declared
    entry_points={
        "console_scripts": [
            "mml-field-generator = mml_field_controller.field_generator_node:main",
            "mml-controller = mml_field_controller.controller_node:main",
            "mml-demo = mml_field_controller.demo:main",
            "mml-coils = mml_field_controller.coilsys:main",
            "mml-wait = mml_field_controller.client:wait_main",
        ],
    },
)
