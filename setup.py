"""Builds the compiled kernels (zform/kernels/build.py); everything else is in pyproject.toml."""

import os
import sys

from setuptools import setup

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from zform.kernels.build import cc

setup(ext_modules=[cc.distutils_extension()])
