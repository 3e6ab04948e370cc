"""The TriTex network: triplanes, network and heads, losses, training, checkpoints, the nn reference."""
