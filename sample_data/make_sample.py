"""Regenerate the built-in sample: ``python3 sample_data/make_sample.py``.

Writes ``sample_tumor_brats2023.nii.gz`` beside this script with
:func:`meshsmooth.sample.write_sample` (deterministic: byte-identical on rerun).
"""

from meshsmooth.sample import write_sample

if __name__ == "__main__":
    print(write_sample())
