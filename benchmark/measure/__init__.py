"""Measurements of the tasks and the training code: ``parity`` (our tasks against
Gymnasium-Robotics Fetch), ``env_throughput`` (env step rates) and its report
``env_bench_report``, ``training_bench_report`` (training throughput against
Stable-Baselines3), ``profile`` (where a training cycle's time goes), ``reproduction`` (a
recorded run replayed at its commit: ``railbench verify``) and ``mutation_report``."""
