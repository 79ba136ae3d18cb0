"""From a blank page to a fitted intuition: skeletons for new envs (``skeleton``), the
(observation, action) data a fit reads (``data``), CPTs estimated with pgmpy (``estimate``)
and written back as ``.intuit`` text (``write``)."""
