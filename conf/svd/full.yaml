# Stable Video Diffusion base folder (local; nothing is downloaded): model_index.json, vae/, image_encoder/, ...
# Set svd.dir=/path/to/stable-video-diffusion-img2vid-xt or the GCRAFTER_SVD_DIR environment variable.
dir: ${oc.env:GCRAFTER_SVD_DIR,null}
tiny_vae: null
