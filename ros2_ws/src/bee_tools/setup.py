from setuptools import find_packages, setup

package_name = "bee_tools"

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
    description="Lab tools without the ros2 CLI (topic list/echo/hz, service call, bag info, preflight) "
                "and the Foxglove WebSocket bridge.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'bee_tool = bee_tools.cli:main',
            'foxglove_bridge_node = bee_tools.foxglove_node:main',
        ],
    },
)
