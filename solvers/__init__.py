"""Model-agnostic numerical machinery: time parametrisation, collocation, root finding, NLP/QP,
identification. Nothing here knows about robots."""
