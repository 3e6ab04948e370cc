"""What every stage runs on: atomic writes, errors, devices and threads, progress, the Snakemake child, code versions."""
