"""Training the reference view synthesizer (the paper's Section 3.2). Not yet implemented:
the synthesizer arrives with issue 4; nothing here is exposed until then."""
