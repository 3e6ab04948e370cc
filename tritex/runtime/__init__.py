"""What every stage runs on: atomic writes, errors, devices, threads, progress, chunks of targets, Snakemake runs, code versions."""
