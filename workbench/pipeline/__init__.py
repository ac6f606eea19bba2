"""One run from a cine series to activations and sound: stages, figures against the truth, the report."""
