"""Execution backends: how a loop built from iictrl blocks is evaluated.

Every block writes its equations once, as plain functions over arrays
(:mod:`iictrl.backends.elementwise` has the helpers); the backends derive
every way of running a loop from those functions:

* python-control's own evaluation (`input_output_response`, `linearize`,
  `find_operating_point`), with the blocks evaluated once each, in
  dependency order (:mod:`iictrl.backends.ordered`);
* :func:`~iictrl.backends.compiled.compile_system` with
  ``backend='numpy'``: the wiring resolved once into index gathers
  (:mod:`iictrl.backends.core`), single runs and batches of cases, the
  batch a fixed-step RK4 vectorized over the cases
  (:func:`~iictrl.backends.compiled.simulate_batch`);
* ``backend='numba'``: one generated, compiled right-hand side per loop
  (:mod:`iictrl.backends.fused`), integrated in compiled code
  (:mod:`iictrl.backends.integrators`: Dormand–Prince 5(4) for single
  runs, RK4 over threads for batches); :mod:`iictrl.backends.kernels` has
  the compiled evaluation of python-control's linear blocks;
* :mod:`iictrl.backends.cache`, the private on-disk cache of the
  generated code.

The public entry points are re-exported at the top level
(:func:`iictrl.compile_system`, :func:`iictrl.simulate_batch`,
:func:`iictrl.set_feedthrough`, :func:`iictrl.set_batch`).
"""
