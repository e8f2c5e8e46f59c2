from setuptools import find_packages, setup

package_name = "bee_experiments"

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
    description="Flight experiments: the perching campaign, hover / track / trim sessions, flight client and reports.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'campaign = bee_experiments.campaign:main',
        ],
    },
)
