"""The loop: Algorithm 1 (``pick_and_throw``: decide a step, then execute it), the run wiring (``run``), the
settings a run records (``settings``) and its per-step log (``log``). Imports every room but ``analysis``/``cli``
(and ``analysis`` only for plots and video)."""
