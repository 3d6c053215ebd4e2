# @package task.backbone
depth: 34
width: 0.25
