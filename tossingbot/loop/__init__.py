"""The loop: Algorithm 1 (``pick_and_throw``: decide a step, then execute it; ``run_loop``: steps one after
another, with the parts they use: ``config``, ``records``, ``grasp_space``, ``landing_watch``, ``decide_ahead``,
``motion``), the run wiring (``run``), the settings a run records (``settings``) and its per-step log (``log``).
Imports every room but ``analysis``/``cli`` (and ``analysis`` only for plots and video)."""
