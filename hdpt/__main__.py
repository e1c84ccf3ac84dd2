from hdpt.cli import main

main()
