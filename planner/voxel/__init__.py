"""View-utility autoencoders (thesis §2.3.1–2.3.2): single-view SAE, multi-view VAE, selective sampling."""
