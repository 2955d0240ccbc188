# Stable Video Diffusion base folder (local; nothing is downloaded): model_index.json, vae/, image_encoder/, ...
# Set svd.dir=/path/to/stable-video-diffusion-img2vid-xt or the GCRAFTER_SVD_DIR environment variable.
dir: ${oc.env:GCRAFTER_SVD_DIR,null}
tiny_vae: null
tiny_image_encoder: null        # the UNet stages use svd.dir's image_encoder/ and feature_extractor/
