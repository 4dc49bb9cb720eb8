"""The optional C extensions dsim._wire (dsim/_wire.c) and processes.trainer._gauss (processes/trainer/_gauss.c),
which need numpy's headers; the rest of the package is declared in pyproject.toml. Without a C compiler the
build skips them and both run in pure Python."""

import numpy
from setuptools import Extension, setup

setup(ext_modules=[Extension(name, [source], include_dirs=[numpy.get_include()], optional=True)
                   for name, source in (("dsim._wire", "dsim/_wire.c"),
                                        ("processes.trainer._gauss", "processes/trainer/_gauss.c"))])
