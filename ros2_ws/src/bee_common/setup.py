import os
from pathlib import Path

from setuptools import find_packages, setup

package_name = "bee_common"

# the stack's config/ (parameter files, graphs, the perching reference) -> share/bee_common/config,
# so the installed entry points find it without the current directory (bee_common.config)
_HERE = Path(__file__).resolve().parent
_CONFIG = _HERE.parents[2] / "config"


def _config_files():
    out = {}
    for f in sorted(_CONFIG.rglob("*")):
        if f.is_file():
            dest = Path("share", package_name, "config", f.parent.relative_to(_CONFIG))
            out.setdefault(str(dest), []).append(os.path.relpath(f, _HERE))
    return sorted(out.items())


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ] + _config_files(),
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="beeflight",
    maintainer_email="beeflight@example.org",
    description="What every beeflight node shares: parameter schema, QoS, node support, real-time scheduling, time grid, rotations, atomic I/O, flight events, config lookup and the graph runner.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
        ],
    },
)
