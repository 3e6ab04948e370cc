"""Scenes of many assets: which mesh goes to which model, split into assets, stylize each, put them back."""
