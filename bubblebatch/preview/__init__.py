"""Contact sheets: orthographic pictures of a run's (or a wedge's) frame caches, drawn with matplotlib."""
