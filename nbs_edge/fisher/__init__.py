"""FisherRF expected information gain: Hessian diagonals per view, scoring, view selection.

Parameter space: the activated Gaussian parameters (``GaussianParams``). Methods for one view's
Hessian diagonal (``compute_hessian``): ``bruteforce`` (per-pixel Jacobians, test oracle),
``exact`` (closed-form Gram accumulation in pure torch), ``gram`` (the compiled kernel's Gram mode,
when built), ``hutchinson`` (unbiased estimate, any differentiable backend).
"""
