"""The thin entry points (``phrit-train``, ``phrit-evaluate``, ``phrit-infer``, ``phrit-fit``,
``phrit-image``) and their shared error helpers (:mod:`phrit.cli.errors`)."""
