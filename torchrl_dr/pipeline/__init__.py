"""The experiment pipeline: cached, content-addressed stages and the runner that wires them.

``runner.run_pipeline(cfg, run_dir)`` runs the paper's experiment; ``stages`` holds one module
per stage (each with a typed config), ``artefacts`` the content-addressed store and its
integrity checks, ``timing`` the wall / CPU timers. Import the submodules directly (this
package imports nothing, so ``torchrl_dr.config`` can reach ``stages.offline`` lazily).
"""
