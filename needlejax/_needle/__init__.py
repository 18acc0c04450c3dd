"""The needle models: what every model is (`base`), the planar needle (`planar`), the spatial
one (`spatial`), and what both derive alike from a saved rollout (`_body`)."""
