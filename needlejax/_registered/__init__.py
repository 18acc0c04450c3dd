"""The registered map: the tissue's motion from image registration (`docs/images.md`)."""
