from nats_jax.app import cli

if __name__ == "__main__":
    cli()
