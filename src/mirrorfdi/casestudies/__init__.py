"""Case studies: complete, fixed set-ups that make results comparable. One module each."""
