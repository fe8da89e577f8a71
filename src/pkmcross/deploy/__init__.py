"""The control step as a dependency-free C library (issue 23).

* :mod:`pkmcross.deploy.sources` — the C sources: the laws written once in C
  (``deploy/c/``) and each robot's terms generated from its declaration
  (:mod:`pkmcross.model.derive_c`); the Makefile and CMakeLists.txt of an export.
* :mod:`pkmcross.deploy.build` — compile them with the system C compiler (``cc``/``gcc``/
  ``clang``) into a cached shared library.
* :mod:`pkmcross.deploy.file` — the controller file ``controller.pkm`` (versioned, CRC-32),
  its writer and reader; :mod:`pkmcross.deploy.config` — a configured controller's law,
  gains, thresholds and model as that file's data (duck-typed: this layer sits under
  ``control``).
* :mod:`pkmcross.deploy.binding` — the library from Python through ``ctypes`` (the
  controllers' ``backend="c"``).

Stands on ``core`` and ``model`` only.
"""

__all__: list = []     # the modules above are the API
