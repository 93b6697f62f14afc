"""One frame made: sampled (``sampler``), rendered, sensed, labelled and checked (``labels``),
encoded and written (``maker.FrameMaker``), whichever backend runs it."""
