"""The TriTex network: triplanes, the network and its heads, losses, training and the checkpoint format."""
