"""The one compiled part of rlqopt, the proxy's C relay (server/proxy/_relay.c); the rest is in pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension("server.proxy._relay", ["server/proxy/_relay.c"], extra_compile_args=["-O2", "-Wall", "-Wextra"])
    ]
)
