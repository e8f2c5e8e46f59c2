from setuptools import find_packages, setup

package_name = "bee_ilc"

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
    description="Perching trajectory generation, iterative learning control and the ILC server.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'ilc_server_node = bee_ilc.ilc_server_node:main',
            'make_trajectory = bee_ilc.make_trajectory:main',
        ],
    },
)
