"""ADC model of a slave unit: gauge strain (microstrain) -> counts, latched at the sync (SPEC 7.1-7.2).

Bridge + amplifier + ADC are lumped into one linear map: counts = offset + gain * strain / ue_per_count, plus Gaussian
gauge/amplifier noise, then mid-tread quantisation to sample_bits and saturation at the rails. The register values
(ADC_GAIN Q4.12, ADC_OFFSET signed Q12.4 counts) are the slave's own (SPEC 6.7).
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from protocol.frames import SampleStatus


@dataclass(frozen=True)
class AdcParams:
    full_scale_ue: float = 1536.0  # strain across 2^bits counts at gain 1.0: 24 ue per count at 6 bits; walking peaks near 1000 ue (seed 2)
    noise_ue_rms: float = 3.0  # gauge + amplifier noise, about 1/8 LSB at 6 bits
    # zero strain reads 1/16 of full scale (4 counts at 6 bits), so swing-phase noise and small negative bending do not saturate
    zero_offset_fraction: float = 0.0625

    RANGES = {"full_scale_ue": (1.0, 1e6), "noise_ue_rms": (0.0, 1e5), "zero_offset_fraction": (-0.5, 0.5)}


def factory_offset_q4(params: AdcParams, sample_bits: int) -> int:
    """The factory ADC offset as a signed Q12.4 count: zero strain reads zero_offset_fraction of full scale."""
    return round(params.zero_offset_fraction * (1 << sample_bits) * 16)


class AdcModel:
    def __init__(self, params: AdcParams, sample_bits: int, rng: random.Random):
        self.params = params
        self.bits = sample_bits
        self.max_count = (1 << sample_bits) - 1
        self.counts_per_ue = (1 << sample_bits) / params.full_scale_ue
        # noise drawn 4096 at a time from a generator seeded by rng: deterministic, and ~20x cheaper per sample than gauss()
        self._noise_gen = np.random.default_rng(rng.getrandbits(64))
        # the draws not consumed yet are _draws[:_left], the next one last (as popped from the end of a list); kept as
        # an array, so a batch takes its draws without a list of floats made and turned back into an array
        self._draws = np.zeros(0)
        self._left = 0
        self.fault = False  # a broken gauge or ADC: every conversion reports ADC_FAULT

    def factory_offset_register(self) -> int:
        """The power-up ADC_OFFSET register value: signed Q12.4 counts."""
        return factory_offset_q4(self.params, self.bits) & 0xFFFF

    def convert(self, strain_ue: float, gain_q12: int, offset_q4: int) -> tuple[SampleStatus, int | None]:
        if self.fault:
            return SampleStatus.ADC_FAULT, None
        left = self._left
        if not left:
            self._draws, left = self._noise_gen.normal(0.0, self.params.noise_ue_rms, 4096), 4096
        left -= 1
        self._left = left
        noisy = strain_ue + self._draws.item(left)
        signed_offset = offset_q4 - 0x10000 if offset_q4 & 0x8000 else offset_q4
        counts = math.floor(signed_offset / 16.0 + (gain_q12 / 4096.0) * noisy * self.counts_per_ue + 0.5)
        if counts < 0:
            return SampleStatus.SAT_LOW, None
        if counts > self.max_count:
            return SampleStatus.SAT_HIGH, None
        return SampleStatus.OK, counts

    @property
    def _noise(self) -> np.ndarray:
        """The draws not consumed yet, the next one last."""
        return self._draws[:self._left]

    def _noise_ahead(self, n: int) -> np.ndarray:
        """Make at least n draws available without consuming any: later blocks go in front, since draws are taken
        from the end (``convert``'s order). Returns the draws not consumed yet, the next one last."""
        while self._left < n:
            block = self._noise_gen.normal(0.0, self.params.noise_ue_rms, 4096)
            self._draws = np.concatenate((block, self._draws[:self._left]))
            self._left += 4096
        return self._draws[:self._left]

    def convert_many(self, strain_ue: np.ndarray, gain_q12: int, offset_q4: int) -> tuple[np.ndarray, np.ndarray]:
        """``convert`` over N strains in a row, bit for bit, without consuming the noise (``consume(n)`` does, once
        the N conversions are kept): (status (N,) uint8, counts (N,) int64, meaningful where status is OK).
        The batch of ordinary cycles."""
        n = len(strain_ue)
        if self.fault:
            return np.full(n, int(SampleStatus.ADC_FAULT), dtype=np.uint8), np.zeros(n, dtype=np.int64)
        noise = self._noise_ahead(n)
        drawn = noise[len(noise) - n:][::-1] if n else np.zeros(0)
        noisy = np.asarray(strain_ue, dtype=float) + drawn
        signed_offset = offset_q4 - 0x10000 if offset_q4 & 0x8000 else offset_q4
        # the same expression as convert: (a + (g * noisy) * c) + 0.5, left to right
        counts = np.floor(signed_offset / 16.0 + (gain_q12 / 4096.0) * noisy * self.counts_per_ue + 0.5).astype(np.int64)
        status = np.where(counts < 0, int(SampleStatus.SAT_LOW),
                          np.where(counts > self.max_count, int(SampleStatus.SAT_HIGH), int(SampleStatus.OK))).astype(np.uint8)
        return status, counts

    def consume(self, n: int) -> None:
        """Drop the next n noise draws: the conversions ``convert_many`` computed were kept."""
        if n > 0 and not self.fault:
            self._noise_ahead(n)
            self._left -= n

    def counts_to_ue(self, counts: float, gain_q12: int = 4096, offset_q4: int | None = None) -> float:
        """Inverse of the noiseless map (for tests and for a host that knows the registers)."""
        reg = self.factory_offset_register() if offset_q4 is None else offset_q4
        off = (reg - 0x10000 if reg & 0x8000 else reg) * 16
        return (counts - off / 256.0) / ((gain_q12 / 4096.0) * self.counts_per_ue)
