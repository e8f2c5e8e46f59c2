from setuptools import find_packages, setup

package_name = "bee_control"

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
    description="Adaptive tracking flight controller (10 kHz), drive-signal mapper and motion-capture bridge.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'controller_node = bee_control.controller_node:main',
            'drive_mapper_node = bee_control.drive_mapper_node:main',
            'mocap_bridge_node = bee_control.mocap_bridge_node:main',
        ],
    },
)
