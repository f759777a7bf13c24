"""The compiled body-state step (host/_bodystate_c.c). Optional: where it does not build (no C compiler), the
package installs without it and host/bodystate.py runs its numpy step (docs/performance.md)."""
from setuptools import Extension, setup

setup(ext_modules=[Extension("host._bodystate_c", ["host/_bodystate_c.c"], optional=True)])
