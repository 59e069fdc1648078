"""The harness around the library: the ``sb3-erp`` command line, configs, run folders, reports,
benchmarks, tuning, videos and sweeps. The library (``sb3_erp.common``, ``sb3_erp.envs``,
``sb3_erp.mt_ppo``) imports nothing from here (an import-linter contract in CI)."""
