"""The settings tree, the workflow config's loading and validation, and Objaverse assets. Light: the Snakefile imports it in any Python that runs Snakemake."""
