"""SUMO highway traffic recording into NGSIM-style tensors (the first stage of the pipeline)."""
