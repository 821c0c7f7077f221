"""The segmentation ensemble (paper, Stage 2): members, fusion, tiling, training, inference.

- ``registry``: member names -> smp architecture + encoder (no torch import).
- ``members``: ``MemberConfig``, ``build_member`` (early or multi-encoder fusion, encoder weights).
- ``fusion``: ``MultiEncoder``, one encoder per 3-channel feature group.
- ``tiling``: vertical tiles with azimuth-wrapping buffers, exact stitching.
- ``losses``: 0.5 Dice + 0.5 CE with per-pixel weights; Void never competes.
- ``inputs``: the stack recipe and its normalisation.
- ``dataset``: ``ScanSample`` from projected folders, masks and pseudo-labels.
- ``train``: ``train_member`` (one member; members train independently).
- ``infer``: per-member logits, ``predict_sample`` (ensemble statistics).
- ``checkpoint``: self-describing checkpoints (``save_checkpoint``, ``load_checkpoint``).
- ``predictions``: prediction folders and ``evaluate_predictions``.
- ``cli``, ``bench``, ``bench_quality``: ``spherelabel train/predict/evaluate`` and benchmarks.

Importing ``models`` imports nothing heavy; torch is loaded by the modules that need it.
"""
