"""Transfer: the methods (the dense correspondence among them) and the bake that writes the result."""
