"""The conventions every part imports: camera model, dataset and wire formats, geodesy, angles (docs/design.md)."""
