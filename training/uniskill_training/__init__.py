"""The UniSkill skill trainer: ISD (inverse skill dynamics) and FSD (forward skill dynamics)
trained jointly from uniskill-data manifests.

The folder ``training/`` of the repository holds this package as ``training/uniskill_training``;
the import name is ``uniskill_training`` (never a plain ``training``, which could clash with
another installed package). Layout, diffusion_policy style:

- ``config``      typed configs (pydantic), YAML + ``--set`` overrides
- ``isd``         ResNet-18 + depth tokens + ST-Transformer -> z
- ``fsd``         InstructPix2Pix-style UNet conditioned on z (pixel or VAE latent space)
- ``losses``      CFG dropout masks and the epsilon-prediction diffusion loss
- ``model``       ISD + FSD together: one ``loss(batch)`` and ``predict(...)``
- ``weights``     local pretrained weights, with the command that fetches them when missing
- ``data``        PairDataset -> batches, the loader position for exact resume
- ``checkpoint``  save / load / keep-last-N
- ``loop``        the training loop (nanoGPT style)
- ``extract``     z for every frame of a manifest or videos -> parquet
- ``evaluate``    k-means + Hungarian accuracy, t-SNE
- ``evaluate_fsd`` FSD against the copy-I_t baseline (MSE, PSNR)
- ``samples``     the sample grids
"""

from uniskill_training.errors import TrainError

__all__ = ["TrainError"]
