"""What every stage runs on: atomic writes, errors, devices, threads, progress, chunks, Snakemake runs, code versions."""
