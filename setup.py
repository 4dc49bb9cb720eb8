"""The optional C extension dsim._wire (dsim/_wire.c), which needs numpy's headers; the rest of the
package is declared in pyproject.toml. Without a C compiler the build skips it and dsim runs in pure Python."""

import numpy
from setuptools import Extension, setup

setup(ext_modules=[Extension("dsim._wire", ["dsim/_wire.c"], include_dirs=[numpy.get_include()], optional=True)])
