"""Rest-time work done once per body: skeleton correspondence, scaling, resampling, morphing,
anchoring and fit-quality criteria (paper §4 and the rest-time half of §5)."""
