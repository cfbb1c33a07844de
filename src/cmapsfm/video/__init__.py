"""Video in: frames decoded in one streaming pass, keyframes picked (no blank, blurred or
near-duplicate frames, enough overlap between consecutive ones), written once to
``WS/frames/`` for the rest of the pipeline."""
