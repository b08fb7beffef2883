from setuptools import find_packages, setup

package_name = "mml_msgs_py"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mml team",
    maintainer_email="mml@example.org",
    description="Interface contract of the mml rig (names, QoS, conversions, schemas)",
    license="Apache-2.0",
    tests_require=["pytest"],  # colcon test runs pytest only when this is declared
)
