"""Image branch of LCPS: SwiftNet-18 features, ImageNet normalisation and weights, ACPA pixel sampling."""

from lcps_model.nn.image.normalize import IMAGENET_MEAN_RGB, IMAGENET_STD_RGB, normalize_images
from lcps_model.nn.image.pixel_sampling import sample_pixel_features
from lcps_model.nn.image.resnet import BasicBlock, ResNet18Encoder
from lcps_model.nn.image.swiftnet import LadderUpsample, SpatialPyramidPooling, SwiftNetResNet18
from lcps_model.nn.image.weights import WeightLoadReport, load_resnet18_weights

__all__ = [
    "IMAGENET_MEAN_RGB",
    "IMAGENET_STD_RGB",
    "BasicBlock",
    "LadderUpsample",
    "ResNet18Encoder",
    "SpatialPyramidPooling",
    "SwiftNetResNet18",
    "WeightLoadReport",
    "load_resnet18_weights",
    "normalize_images",
    "sample_pixel_features",
]
