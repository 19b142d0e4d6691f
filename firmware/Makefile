# Host build of the protocol core's unit test: `make -C firmware test`.
# Output goes under the crate's target/ directory, which git ignores.
CC ?= gcc
CFLAGS ?= -std=c99 -pedantic -Wall -Wextra -Werror -Wconversion -Wshadow -O2
BUILD ?= ../target/firmware

test: $(BUILD)/test_protocol
	$(BUILD)/test_protocol test/vectors.txt

$(BUILD)/test_protocol: ppy_protocol.c ppy_protocol.h test/test_protocol.c
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -I. -o $@ ppy_protocol.c test/test_protocol.c

clean:
	rm -rf $(BUILD)

.PHONY: test clean
