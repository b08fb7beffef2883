from setuptools import find_packages, setup

package_name = "mml_sim"
shims = ["swimmer", "recorder", "sweep", "reproduce", "bag"]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # ros2 run looks for <prefix>/lib/<package>/<executable>
        ("lib/" + package_name, ["shims/" + s for s in shims]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mml team",
    maintainer_email="mml@example.org",
    description="Magneto-elastic micro-swimmer simulator, recorder and paper tools",
    license="Apache-2.0",
    tests_require=["pytest"],  # colcon test runs pytest only when this is declared
    entry_points={
        "console_scripts": [
            "mml-swimmer = mml_sim.swimmer_node:main",
            "mml-recorder = mml_sim.recorder:main",
            "mml-sweep = mml_sim.sweep:main",
            "mml-reproduce = mml_sim.reproduce:main",
            "mml-bag = mml_sim.bag:main",
        ],
    },
)
