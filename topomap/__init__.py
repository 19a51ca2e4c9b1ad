"""topomap: topological nodes along a mapped route and a node label for every frame."""
