"""Transfer: the methods that colour a target from its source, and the bake that writes the result."""
