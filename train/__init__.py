"""Training the reference view synthesizer (the paper's Section 3.2): the jitted train step
(``train.trainer``) and the resumable, checkpointed loop (``train.loop``, ``jaxpix train``)."""
