# @package _global_
# Paper ablation "w/o D.S.C.": holistic DeformNets / InvDeformNets, the same total depth.
tag: no_skip
label: w/o D.S.C.
task:
  network:
    deformnet:
      form: holistic
