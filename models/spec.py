"""What the networks are, without torch: the architectures, the input channels, the compute types.

Configs and the command line read these names; importing them costs nothing.
"""

IN_CHANNELS = 4  # r, g, b, depth
ARCHS = ("unet-small", "unet-resnet18")
DEFAULT_ARCH = "unet-small"
DTYPES = ("auto", "bf16", "fp32")
DEVICES = ("auto", "cpu", "cuda")  # "auto": CUDA when torch sees one
