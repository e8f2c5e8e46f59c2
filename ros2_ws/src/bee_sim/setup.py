from setuptools import find_packages, setup

package_name = "bee_sim"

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
    maintainer="beeflight",
    maintainer_email="beeflight@example.org",
    description="Plant simulator (true dynamics, actuators, wall, floor) and motion-capture emulator.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'plant_simulator_node = bee_sim.plant_simulator_node:main',
            'mocap_emulator_node = bee_sim.mocap_emulator_node:main',
        ],
    },
)
