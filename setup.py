"""The one compiled part of rlqopt, the proxy's C relay (server/proxy/_relay.c); the rest is in pyproject.toml.

The relay uses epoll and eventfd, so it is built on Linux only, and it is optional: without a compiler the
install still succeeds (setuptools reports the failed build and goes on), and the proxy relays in Python.
"""

import sys

from setuptools import Extension, setup

RELAY = Extension(
    "rlqopt.server.proxy._relay", ["server/proxy/_relay.c"], extra_compile_args=["-O2", "-Wall", "-Wextra"],
    optional=True
)

setup(ext_modules=[RELAY] if sys.platform.startswith("linux") else [])
