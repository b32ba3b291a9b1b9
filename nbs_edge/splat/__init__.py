"""3D Gaussian Splatting core: model, rasterize() backends, losses, densification, trainer, metrics, PLY."""
