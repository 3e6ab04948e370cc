"""Pictures and the HTML gallery of a run, and the headless browser that opens it."""
