#!/bin/bash
# After .gpu6-9 were copied into /tmp/vtk: install vtk + pyvista (for bench_viewer) into /tmp/site.
cd /tmp/vtk && cat vtk.part.0 vtk.part.1 vtk.part.2 > vtk-9.7.2-cp312-cp312-manylinux2014_x86_64.manylinux_2_17_x86_64.whl && rm vtk.part.*
python3 -m pip install -q --no-index --no-deps --target /tmp/site /tmp/vtk/*.whl 2>&1 | tail -3
PYTHONPATH=/tmp/site python3 -c "import pyvista, vtk; print(pyvista.__version__, vtk.vtkVersion.GetVTKVersion())"
