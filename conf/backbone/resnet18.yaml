# @package task.backbone
# ResNet-18 (phrit.nets.resnet), trained from scratch; width 0.25 on a CPU (size=paper: 1.0).
depth: 18
width: 0.25
