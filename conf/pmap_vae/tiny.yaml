# Tiny PointMapVAE (1.23 M parameters, x2 downsampling like svd/tiny): gcrafter.models.tiny.TINY_PMAP_VAE, the
# one set the tests, benchmarks and --tiny-random use. Keys added here (or on the command line, e.g.
# pmap_vae.dec_layers_per_block=3, or by an ablation row) override single values.
_target_: gcrafter.models.tiny.pmap_vae_config
