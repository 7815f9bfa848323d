"""The render quality benchmark's estimate of a frame's PSNR against the converged image."""
import numpy as np

from benchmarks.quality import converged_psnr, psnr, reference_mse


def test_two_noisy_references_give_the_psnr_against_the_noise_free_image():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0.2, 0.8, (360, 640, 3))
    img = truth + rng.normal(0.0, 0.01, truth.shape)  # 40 dB from the truth
    ref_a, ref_b = (truth + rng.normal(0.0, 0.02, truth.shape) for _ in range(2))  # 34 dB each
    assert abs(psnr(img, ref_a) - 10 * np.log10(1 / 5e-4)) < 0.05  # the plain score: 33 dB, mostly the reference's
    assert abs(reference_mse(ref_a, ref_b) - 4e-4) < 1e-5
    assert abs(converged_psnr(img, ref_a, ref_b) - 40.0) < 0.1
    assert converged_psnr(truth, ref_a, ref_b) > 55  # nothing left but the estimate's own scatter
