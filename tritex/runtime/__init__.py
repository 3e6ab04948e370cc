"""What every stage runs on: atomic writes, errors, devices, threads, progress, Snakemake runs, code versions."""
