"""Pictures and the HTML gallery of a run."""
