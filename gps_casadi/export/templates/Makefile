# Builds the exported initializer with only a C99 compiler and libm.
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
SRC = @P@.c @P@_casadi.c
all: example lib@P@.a
example: example.c $(SRC) @P@.h @P@_casadi.h
	$(CC) $(CFLAGS) -o $@ example.c $(SRC) -lm
lib@P@.a: $(SRC) @P@.h @P@_casadi.h
	$(CC) $(CFLAGS) -c @P@.c -o @P@.o
	$(CC) $(CFLAGS) -c @P@_casadi.c -o @P@_casadi.o
	ar rcs $@ @P@.o @P@_casadi.o
lib@P@.so: $(SRC) @P@.h @P@_casadi.h
	$(CC) $(CFLAGS) -fPIC -shared -o $@ $(SRC) -lm
clean:
	rm -f example *.o *.a *.so
.PHONY: all clean
