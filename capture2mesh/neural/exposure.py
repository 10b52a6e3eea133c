"""Per-photo exposure, an add-on of the colour loss: a learned gain per training photo and colour
channel, so that the brightness a photo's auto-exposure, flash or white balance gave it is neither
baked into the surface's colour nor explained by floaters in front of that camera.

    colour of a ray of training photo i = g_i ⊙ C(r),   log g_i centred on its mean over the photos

The centring makes the photos' mean exposure the neutral one: the mesh's colours and its texture
are C(r) alone. A held-out photo is rendered at the gain of its neighbours in capture order
(`for_unseen`); the exposure-matched PSNR below fits its gain on each half of the photo instead and
grades the other half.
"""

from __future__ import annotations

import torch


class Exposure(torch.nn.Module):
    """log g: training photos × 3 (RGB), zero at the start (every photo as exposed as the mean)."""

    def __init__(self, photos: int, device: torch.device):
        super().__init__()
        self.log_gain = torch.nn.Parameter(torch.zeros(photos, 3, device=device))

    @classmethod
    def learned(cls, gains: dict[str, list[float]], device: torch.device) -> tuple[Exposure, list[str]]:
        """The exposure a train stage recorded (its manifest's `exposure_gains`), and its photos' names."""
        exposure = cls(len(gains), device)
        with torch.no_grad():
            exposure.log_gain.copy_(torch.tensor(list(gains.values()), device=device).log())
        return exposure, list(gains)

    def gains(self) -> torch.Tensor:
        """g: photos × 3, their log centred on the mean photo."""
        return torch.exp(self.log_gain - self.log_gain.mean(0))

    def expose(self, colour: torch.Tensor, photo: torch.Tensor) -> torch.Tensor:
        """Each ray's rendered colour (rays × 3) as its photo `photo` (rays, indices) recorded it."""
        return colour * self.gains()[photo]

    def for_unseen(self, order: list[str], trained: list[str], unseen: list[str]) -> torch.Tensor:
        """Gains (len(unseen) × 3) to render photos the model was not trained on: the mean gain of
        the training photos just before and after each in capture order (`order`, every photo's
        name; `trained`, the training photos' in the order of the gains), as a camera's exposure
        drifts over a capture; 1 (the mean photo) where neither neighbour is a training photo."""
        gains, index = self.gains(), {name: i for i, name in enumerate(trained)}
        rows = []
        for name in unseen:
            at = order.index(name)
            near = [index[n] for n in (order[at - 1] if at else None, order[at + 1] if at + 1 < len(order) else None)
                    if n in index]
            rows.append(gains[near].mean(0) if near else torch.ones(3, device=gains.device))
        return torch.stack(rows)

    @torch.no_grad()
    def figures(self, names: list[str]) -> dict:
        """The gains learned: the darkest and brightest photo (mean of the channels) and every photo's RGB."""
        gains = self.gains().cpu()
        brightness = gains.mean(1)
        return {"exposure_gain_range": [round(float(brightness.min()), 3), round(float(brightness.max()), 3)],
                "exposure_gains": {name: [round(float(v), 3) for v in gain] for name, gain in zip(names, gains)}}


def exposure_matched_error(render: torch.Tensor, photo: torch.Tensor) -> torch.Tensor:
    """Mean squared error over a held-out photo (H × W × 3) once the render's brightness is matched
    to it: each half of the frame (left, right) is graded with the per-channel gain that best fits
    the render to the other half (least squares). How well the model predicts the photo once the
    photo's exposure, which no other photo tells, is known (NeRF-W's test protocol, both ways)."""
    middle = photo.shape[1] // 2
    halves = (slice(0, middle), slice(middle, photo.shape[1]))
    errors = []
    for graded, fitted in (halves, halves[::-1]):
        fit_render, fit_photo = render[:, fitted].reshape(-1, 3), photo[:, fitted].reshape(-1, 3)
        gain = (fit_render * fit_photo).sum(0) / (fit_render * fit_render).sum(0).clamp_min(1e-12)
        errors.append(((render[:, graded] * gain - photo[:, graded]) ** 2).sum())
    return sum(errors) / photo.numel()
