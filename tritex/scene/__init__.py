"""Scenes of many assets: split into assets, stylize each, put them back."""
