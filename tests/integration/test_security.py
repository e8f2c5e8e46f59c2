"""DDS security with the installed wheels: the PyPI Fast DDS (ros_fastrtps 2.14.5) is built without
-DSECURITY=ON, so authentication, access control and encryption are unavailable (README, "Who may
steer the robot"). What must hold: asking for enforced security never yields an unsecured node."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.graph    # creates a DDS participant (in a child process)

_MAKE_NODE = r"""
import rclpy
rclpy.init()
try:
    rclpy.create_node("bf_secure")
except Exception as exc:
    print("REFUSED", exc)
else:
    print("CREATED")
"""

# rcl only checks that the enclave's files exist before handing them to the rmw; the rmw must then refuse.
_ENCLAVE_FILES = ("identity_ca.cert.pem", "cert.pem", "key.pem", "permissions_ca.cert.pem",
                  "governance.p7s", "permissions.p7s")


def test_enforced_security_is_refused_not_silently_ignored(ros_env, tmp_path):
    enclave = tmp_path / "keystore" / "enclaves" / "bee"
    enclave.mkdir(parents=True)
    for f in _ENCLAVE_FILES:
        (enclave / f).write_text("placeholder\n")
    env = dict(os.environ, **ros_env, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
               ROS_SECURITY_KEYSTORE=str(tmp_path / "keystore"), ROS_SECURITY_ENCLAVE_OVERRIDE="/bee")
    p = subprocess.run([sys.executable, "-c", _MAKE_NODE], env=env, capture_output=True, text=True, timeout=60)
    assert "CREATED" not in p.stdout, p.stdout
    assert "REFUSED" in p.stdout and "security libraries" in p.stdout, p.stdout + p.stderr[-2000:]
